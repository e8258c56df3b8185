"""The ``skyway`` parser: one-line errors, and values that start with a minus sign."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from gcs.cli import _join_signed_values, build_parser, main


def test_a_southern_home_is_a_value_not_an_option() -> None:
    argv = _join_signed_values(["sim", "mavlink", "--home", "-33.87,151.21,0", "--speedup", "5"])
    args = build_parser().parse_args(argv)
    assert args.home == "-33.87,151.21,0"
    assert args.speedup == 5


def test_unknown_command_exits_2_with_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["nosuch"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nosuch" in err[0]


def test_the_command_modules_do_not_import_the_cli_that_loads_them() -> None:
    """gcs.cli loads gcs.cmd_* by name; they take what they share from gcs.cliutil, so that
    there is no import circle (and the exit codes are defined once)."""
    import ast
    from pathlib import Path

    import gcs.cli
    import gcs.cliutil

    gcs_dir = Path(gcs.cli.__file__).parent
    for path in sorted(gcs_dir.glob("*.py")):
        if path.name in ("cli.py", "__main__.py", "__init__.py"):
            continue
        tree = ast.parse(path.read_text())
        imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        assert "gcs.cli" not in imported, path.name
        text = path.read_text()
        assert ("EXIT_OK = " not in text and "EXIT_INFEASIBLE = " not in text) or \
            path.name == "cliutil.py", path.name
    assert (gcs.cli.EXIT_ABORTED, gcs.cli.EXIT_BAD_INPUT) == (gcs.cliutil.EXIT_ABORTED, 2)


# What a simulator or ``skyway --help`` never needs, and takes most of a second to import.
HEAVY = ("scipy", "cvxpy", "highspy", "osqp", "textual")


@pytest.mark.slow  # a child process: a fresh interpreter, so that nothing is imported yet
def test_the_parser_and_the_simulator_commands_import_no_solver_gui_or_scipy() -> None:
    code = ("import sys\n"
            "from gcs.cli import build_parser\n"
            "build_parser()\n"
            "import gcs.sim_mavlink, gcs.sim_tello\n"
            f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parents[1], check=True, timeout=60)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
