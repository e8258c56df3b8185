"""``skyway plan`` and ``skyway planners`` on the bundled Sydney map, in process and as a
process."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.cli import main
from maps.load import load_map
from maps.network import build_network
from planners.energy import PROFILES
from planners.plan import Plan, Request, Stop
from planners.verify import verify

A, B = "sydney-tower", "crown-sydney"  # far enough apart for a charging stop with payload


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def plan_from_json(raw: dict[str, object]) -> Plan:
    stops = tuple(Stop(**s) for s in raw["stops"])  # type: ignore[attr-defined]
    keys = ("planner", "source", "destination", "depart_s", "arrive_s", "flight_s", "charge_s",
            "wait_s", "solve_ms", "soc_arrive")
    return Plan(path=tuple(raw["path"]), stops=stops, **{k: raw[k] for k in keys})  # type: ignore[arg-type]


def test_planners_lists_the_back_ends(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "planners")
    assert code == 0
    names = [line.split()[0] for line in out.splitlines()]
    assert "paper" in names and "exact" in names
    code, out, _ = run(capsys, "planners", "--json")
    assert {"paper", "exact"} <= {row["name"] for row in json.loads(out)}


def test_plan_json_verifies_against_the_network(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(capsys, "plan", "--from", A, "--to", B, "--planner", "exact",
                         "--payload", "30", "--soc", "0.5", "--json")
    assert code == 0, err
    raw = json.loads(out)
    assert raw["feasible"] is True and raw["planner"] == "exact"
    assert raw["path"][0] == A and raw["path"][-1] == B
    assert raw["stops"], "this request needs a charging stop"
    city = load_map("sydney-cbd")
    prof = PROFILES["cbd-demo"]
    g = build_network(city, width_m=prof.width_m, max_range_m=city.max_range_m)
    req = Request(A, B, payload_kg=30.0, soc=0.5)
    assert verify(plan_from_json(raw), g, prof, req) == []


def test_plan_table(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "plan", "--from", A, "--to", B, "--planner", "paper",
                       "--payload", "30", "--soc", "0.5")
    assert code == 0
    assert "stop 1" in out and "SoC" in out and "leg 1:" in out


def test_infeasible_exits_3(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "plan", "--from", A, "--to", B, "--planner", "exact",
                       "--payload", "5000", "--json")
    assert code == 3
    raw = json.loads(out)
    assert raw["feasible"] is False and "too heavy" in raw["reason"]


def test_bad_input_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(capsys, "plan", "--from", A, "--to", "atlantis")
    assert code == 2 and "'atlantis'" in err and len(err.strip().splitlines()) == 1
    code, _, err = run(capsys, "plan", "--from", A)
    assert code == 2 and "--to" in err
    code, _, err = run(capsys, "plan", "--from", A, "--to", B, "--planner", "oracle")
    assert code == 2 and "oracle" in err
    code, _, err = run(capsys, "plan", "--from", A, "--to", B, "--soc", "1.5")
    assert code == 2 and "soc" in err


def test_batch(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    reqs = [
        {"source": A, "destination": B},
        {"source": B, "destination": A, "payload_kg": 30, "soc": 0.5},
        {"source": A, "destination": "atlantis"},
    ]
    path = tmp_path / "requests.jsonl"
    path.write_text("\n".join(json.dumps(r) for r in reqs) + "\n", encoding="utf-8")
    code, out, err = run(capsys, "plan", "--batch", str(path), "--planner", "exact")
    lines = [json.loads(x) for x in out.splitlines()]
    assert code == 3, err  # the third request is infeasible
    assert [x["feasible"] for x in lines] == [True, True, False]
    assert [x["source"] for x in lines[:2]] == [A, B]
    assert "'atlantis'" in lines[2]["reason"]


def test_batch_bad_line_names_its_number(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    path = tmp_path / "bad.jsonl"
    path.write_text(json.dumps({"source": A, "destination": B}) + "\n{oops\n", encoding="utf-8")
    code, out, err = run(capsys, "plan", "--batch", str(path))
    assert code == 2 and f"{path}:2" in err and out == ""
    path.write_text(json.dumps({"source": A, "destination": B, "soc": "full"}) + "\n",
                    encoding="utf-8")
    code, _, err = run(capsys, "plan", "--batch", str(path))
    assert code == 2 and f"{path}:1" in err and "'soc'" in err


@pytest.mark.slow
def test_console_script_end_to_end() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", "plan", "--from", A, "--to", B, "--json"],
        capture_output=True, text=True, timeout=120, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["feasible"] is True


def test_a_batch_prepares_its_planner_before_the_first_request(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # ``exact``'s hop table (planners.exact_hops) is built before the batch, not inside the
    # first long trip's solve time; these short trips alone would never build it.
    from gcs.cmd_map import network_from_args
    from gcs.cmd_plan import _run_batch
    from planners.exact import ExactPlanner
    from planners.exact_hops import hop_table

    _city, graph, profile = network_from_args(argparse.Namespace(map="testbed", drone=None))
    graph = graph.copy()  # an index of its own: no other test has built its table
    planner = ExactPlanner(graph, profile)
    assert not hop_table(planner.idx).ready
    lines = [(1, Request("A", "B")), (2, Request("B", "C"))]
    assert _run_batch(planner, graph, profile, lines) == 0
    assert len(capsys.readouterr().out.splitlines()) == 2
    assert hop_table(planner.idx).ready
