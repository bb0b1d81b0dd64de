"""The library versions in the designs' cache key are those importlib.metadata reports,
read from the dist-info folder names (start-up never imports importlib.metadata), and
importlib.metadata itself answers where the folder names cannot."""

from __future__ import annotations

import sys
from importlib import metadata

from flypend.controllers import lqr


def _by_metadata(dists: tuple[str, ...]) -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for d in dists:
        try:
            out[d] = metadata.version(d)
        except metadata.PackageNotFoundError:
            out[d] = None
    return out


def test_the_versions_are_importlib_metadatas():
    dists = ("control", "slycot", "scipy", "numpy", "pymavlink", "no-such-dist-here")
    fast = lqr._installed_versions(dists)
    assert fast is not None  # this environment's site-packages hold plain dist-info folders
    assert fast == _by_metadata(dists)
    expected = ";".join(f"{d}={v or 'none'}" for d, v in _by_metadata(lqr._DISTS).items())
    assert lqr._library_versions() == expected


def test_the_first_folder_on_the_path_wins_and_names_are_normalised(tmp_path, monkeypatch):
    first, second = tmp_path / "first", tmp_path / "second"
    for folder, name, version in (
        (first, "Foo_Bar", "1.2"),
        (second, "foo.bar", "9.9"),
        (second, "other", "3.0"),
    ):
        info = folder / f"{name}-{version}.dist-info"
        info.mkdir(parents=True)
        (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    monkeypatch.setattr(sys, "path", [str(tmp_path / "missing"), str(first), str(second)])
    assert lqr._installed_versions(("foo-bar", "Other", "absent")) == {
        "foo-bar": "1.2",
        "Other": "3.0",
        "absent": None,
    }
    dists = ("foo-bar", "Other", "absent")
    assert lqr._installed_versions(dists) == _by_metadata(dists)


def test_what_folder_names_cannot_tell_goes_to_importlib_metadata(tmp_path, monkeypatch):
    (tmp_path / "legacy.egg-info").mkdir()
    (tmp_path / "noversion.dist-info").mkdir()
    archive = tmp_path / "lib.zip"
    archive.write_bytes(b"PK\x05\x06" + bytes(18))  # an empty zip archive
    for path, dist in (
        (tmp_path, "legacy"),
        (tmp_path, "noversion"),
        (archive, "anything"),
        (tmp_path / "x.egg", "anything"),
    ):
        monkeypatch.setattr(sys, "path", [str(path)])
        assert lqr._installed_versions((dist,)) is None, (path, dist)
