"""What start-up imports: every command's parser is light, and ``flypend run``'s path to
its first step with the designs on disk pulls in none of the extras (start-up time;
measured by ``flypend bench --target startup``, not here)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

#: None of these may be imported by building the parser of every command (parsing a
#: scenario's name loads the scenarios, which the commands that take one need anyway).
NOT_FOR_PARSING = (
    "numpy", "fmpy", "pymavlink", "scipy", "control", "matplotlib", "tqdm", "dask",
    "rerun", "flypend.controllers", "flypend.link", "flypend.fmu", "flypend.harness.live",
    "flypend.harness.cosim",
)  # fmt: skip
#: None of these may be imported before a warm run's first step.
NOT_FOR_RUNNING = (
    "scipy", "control", "matplotlib", "tqdm", "dask", "rerun", "multiprocessing",
    "urllib.request", "flypend.harness.live", "flypend.harness.sweeps",
    "importlib.metadata", "email",
)  # fmt: skip
#: The other commands' modules, which ``flypend run``'s command line does not build.
OTHER_COMMANDS = tuple(
    f"flypend.harness.cli.{m}"
    for m in (
        "bench", "control", "design", "experiment", "fmu", "forward_pose", "link", "physics",
        "plot", "radio", "sitl", "sweep",
    )
)  # fmt: skip


def _imported(code: str, names: tuple[str, ...]) -> list[str]:
    probe = f"import sys\n{code}\nprint(*[n for n in {names!r} if n in sys.modules])"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return out.stdout.split()


def test_every_commands_parser_imports_nothing_heavy():
    code = textwrap.dedent(
        """
        from flypend.harness.cli.main import build_parser
        build_parser()
        """
    )
    assert _imported(code, NOT_FOR_PARSING) == []


def test_the_blas_thread_limit_comes_before_numpy_and_yields_to_the_user():
    code = textwrap.dedent(
        """
        import os
        from flypend.harness.cli.main import limit_blas_threads
        os.environ.pop("OPENBLAS_NUM_THREADS", None)
        limit_blas_threads()
        assert os.environ["OPENBLAS_NUM_THREADS"] == "1"
        os.environ["OPENBLAS_NUM_THREADS"] = "2"
        limit_blas_threads()
        assert os.environ["OPENBLAS_NUM_THREADS"] == "2"
        """
    )
    assert _imported(code, ("numpy",)) == []


def test_a_warm_run_imports_no_extras_before_its_first_step(tmp_path):
    code = textwrap.dedent(
        f"""
        from flypend.harness.cli.main import parse_command_line
        from flypend.harness.cli.options import scenario_overrides
        from flypend.harness.core import design_cache
        from flypend.harness.cosim.master import Runner, Simulation
        from flypend.harness.scenario import load_scenario
        args = parse_command_line(["run", "circle", "--no-figures", "--quiet"])
        design_cache.default_dir = lambda: design_cache.Path({str(tmp_path)!r})
        Simulation(Runner().plant, load_scenario(args.scenario, scenario_overrides(args)))
        """
    )
    first = _imported(code, NOT_FOR_RUNNING)  # solves the designs: scipy, control
    assert "control" in first
    assert _imported(code, NOT_FOR_RUNNING + OTHER_COMMANDS) == []


def test_a_command_line_naming_its_command_builds_that_commands_parser_alone():
    code = textwrap.dedent(
        """
        from flypend.harness.cli.main import parse_command_line
        parse_command_line(["--traceback", "run", "circle", "--no-figures", "--quiet"])
        """
    )
    assert _imported(code, OTHER_COMMANDS + ("flypend.harness.cli.run",)) == [
        "flypend.harness.cli.run"
    ]
    every = "from flypend.harness.cli.main import build_parser\nbuild_parser()"
    assert _imported(every, OTHER_COMMANDS) == list(OTHER_COMMANDS)


def test_the_command_line_is_parsed_with_the_collector_off_then_what_it_loaded_is_frozen():
    code = textwrap.dedent(
        """
        import gc
        from flypend.harness.cli import main
        seen = []
        build = main.build_parser
        def probe(*args):
            seen.append(gc.isenabled())
            return build(*args)
        main.build_parser = probe
        assert gc.get_freeze_count() == 0
        main.parse_command_line(["run", "circle", "--no-figures", "--quiet"])
        assert seen == [False], seen
        assert gc.isenabled()
        assert gc.get_freeze_count() > 10000, gc.get_freeze_count()
        """
    )
    assert _imported(code, ("numpy",)) == ["numpy"]  # the scenario's name loaded it
