"""The suite's own rule: a test that opens an internet socket or starts a child process runs on
the wall clock and fails unless it is marked ``slow`` (tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest_plugins = ["pytester"]
CONFTEST = Path(__file__).with_name("conftest.py")


@pytest.mark.slow  # runs pytest in a child process
def test_an_unmarked_socket_or_process_test_fails_and_a_marked_one_passes(
    pytester: pytest.Pytester,
) -> None:
    pytester.makeconftest(CONFTEST.read_text())
    pytester.makeini("[pytest]\nmarkers =\n    slow: wall clock\n")
    pytester.makepyfile(test_rule="""
        import socket
        import subprocess
        import sys

        import pytest

        def test_plain():
            socket.socketpair()[0].close()  # a local pair, as asyncio makes: not the wall clock

        def test_unmarked_socket():
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM).close()

        def test_unmarked_process():
            subprocess.run([sys.executable, "-c", "pass"], check=True)

        @pytest.mark.slow
        def test_marked():
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM).close()
    """)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=4, errors=2)
    result.stdout.fnmatch_lines([
        "*test_unmarked_socket opened an internet socket (wall clock) but is not marked slow*",
        "*test_unmarked_process started a child process (wall clock) but is not marked slow*",
    ])
