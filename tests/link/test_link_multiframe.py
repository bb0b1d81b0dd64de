"""Several whole frames in one datagram (as the mocap feed sends pose + marker)."""

import pytest

from flypend.link.codec import LinkEnd
from flypend.link.messages import MarkerSample, MocapPose


def _ends():
    tx = LinkEnd.mocap(system_id=1, component_id=197, peer_system=255)
    rx = LinkEnd.mocap(system_id=255, component_id=190, peer_system=1)
    return tx, rx


def test_two_frames_in_one_datagram_are_both_delivered_in_order():
    tx, rx = _ends()
    pose = tx.pack_mocap(5000, (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0))
    marker = tx.pack_marker(5000, (1.0, 2.0, 4.15))
    msgs = rx.feed(pose + marker, 0.01)
    assert [type(m) for m in msgs] == [MocapPose, MarkerSample]
    assert msgs[0].position_o == (1.0, 2.0, 3.0)
    assert msgs[1].marker_o == pytest.approx((1.0, 2.0, 4.15), abs=1e-6)  # float32 on the wire
    assert rx.stats.delivered == 2 and rx.stats.corrupted == 0


def test_a_corrupted_frame_spoils_only_itself_and_counts_once_per_datagram():
    tx, rx = _ends()
    pose = tx.pack_mocap(0, (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0))
    marker = bytearray(tx.pack_marker(0, (1.0, 2.0, 4.15)))
    marker[12] ^= 0x5A  # payload byte: the CRC fails
    msgs = rx.feed(pose + bytes(marker), 0.0)
    assert [type(m) for m in msgs] == [MocapPose]
    assert rx.stats.corrupted == 1
    bad_pose = bytearray(pose)
    bad_pose[14] ^= 0x01
    assert rx.feed(bytes(bad_pose) + bytes(marker), 0.0) == []
    assert rx.stats.corrupted == 2


def test_a_cut_datagram_falls_back_to_the_robust_parser():
    tx, rx = _ends()
    pose = tx.pack_mocap(0, (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0))
    marker = tx.pack_marker(0, (1.0, 2.0, 4.15))
    msgs = rx.feed(pose + marker[:-3], 0.0)
    assert [type(m) for m in msgs] == [MocapPose]
    assert rx.stats.corrupted == 1
    assert [type(m) for m in rx.feed(marker, 0.0)] == [MarkerSample]
