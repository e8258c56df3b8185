"""Flight logs: the data directory, durable JSON Lines, torn lines after a kill -9, summaries."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from gcs import flightlog
from gcs.flightlog import FlightLog, FlightLogError, find_log, list_logs, read_log, summarize
from gcs.runner import Aborted, Delivered, LegStarted, StopReached


def test_data_dir_honours_the_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("SKYWAY_DATA_DIR", str(tmp_path / "d"))
    assert flightlog.flights_dir() == tmp_path / "d" / "flights"
    monkeypatch.delenv("SKYWAY_DATA_DIR")
    import platformdirs

    assert flightlog.flights_dir() == Path(platformdirs.user_data_dir("skyway", False)) / "flights"


def test_records_round_trip_and_ids_are_safe(monkeypatch: pytest.MonkeyPatch,
                                             tmp_path: Path) -> None:
    monkeypatch.setenv("SKYWAY_DATA_DIR", str(tmp_path))
    with FlightLog.create("a/b", "c d") as log:
        log.write({"kind": "start", "plan": {"depart_s": 0.0}})
        log.write(LegStarted(t=1.5, frm="a/b", to="c d", leg=0, legs=1, length_m=10.0,
                             soc=1.0, planned_soc=1.0).to_json())
    assert log.path.parent == tmp_path / "flights"
    assert "/" not in log.id and " " not in log.id
    assert log.id.endswith("-a_b-c_d")
    recs = read_log(log.path)
    assert [r["kind"] for r in recs] == ["start", "leg_started"]
    assert recs[1]["frm"] == "a/b" and recs[1]["t"] == 1.5
    assert all(isinstance(r["wall"], float) for r in recs)
    assert find_log(log.id) == log.path
    assert find_log(log.id[:12]) == log.path
    assert log.tlog_path == log.path.with_suffix(".tlog")


def test_a_torn_last_line_is_skipped_but_a_bad_middle_line_is_named(tmp_path: Path) -> None:
    p = tmp_path / "x.jsonl"
    p.write_text('{"kind": "start"}\n{"kind": "progress", "t": 1}\n{"kind": "prog', "utf-8")
    assert [r["kind"] for r in read_log(p)] == ["start", "progress"]
    p.write_text('{"kind": "start"}\nnot json\n{"kind": "end"}\n', "utf-8")
    with pytest.raises(FlightLogError, match="line 2"):
        read_log(p)
    with pytest.raises(FlightLogError, match="no flight log 'zz'"):
        find_log("zz", directory=tmp_path)


@pytest.mark.slow
def test_kill_9_leaves_every_written_record(tmp_path: Path) -> None:
    """A writer killed with SIGKILL mid-stream: every record it reported written is readable."""
    script = textwrap.dedent(f"""
        import sys, time
        from pathlib import Path
        from gcs.flightlog import FlightLog
        log = FlightLog(Path({str(tmp_path / "k.jsonl")!r}))
        for i in range(100000):
            log.write({{"kind": "progress", "t": float(i), "pad": "x" * 200}})
            print(i, flush=True)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    seen = -1
    for line in proc.stdout:
        seen = int(line)
        if seen >= 200:
            break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    recs = read_log(tmp_path / "k.jsonl")
    assert len(recs) >= seen + 1
    assert [r["t"] for r in recs] == [float(i) for i in range(len(recs))]


def test_summary_of_a_delivery_and_of_a_log_cut_short(tmp_path: Path) -> None:
    plan = {"planner": "exact", "source": "A", "destination": "B", "depart_s": 0.0,
            "arrive_s": 300.0, "path": ["A", "C", "B"],
            "stops": [{"node": "C", "arrive_s": 100.0, "soc_arrive": 0.4, "wait_s": 0.0,
                       "charge_s": 50.0, "depart_s": 150.0, "soc_depart": 0.9}]}
    events = [
        {"kind": "start", "source": "A", "destination": "B", "vehicle": "sim", "plan": plan},
        LegStarted(t=0.0, frm="A", to="C", leg=0, legs=2, length_m=1.0, soc=1.0,
                   planned_soc=1.0).to_json(),
        StopReached(t=101.0, node="C", soc=0.41, planned_soc=0.4, x=0, y=0, z=0,
                    offset_m=0.2).to_json(),
        LegStarted(t=152.0, frm="C", to="B", leg=1, legs=2, length_m=1.0, soc=0.9,
                   planned_soc=0.9).to_json(),
    ]
    with FlightLog(tmp_path / "f1.jsonl") as log:
        for e in events:
            log.write(e)
    cut = summarize(tmp_path / "f1.jsonl")
    assert cut.outcome == "incomplete"
    with FlightLog(tmp_path / "f1.jsonl") as log:
        log.write(Delivered(t=305.0, node="B", soc=0.5, offset_m=0.3).to_json())
    s = summarize(tmp_path / "f1.jsonl")
    assert s.outcome == "delivered"
    assert s.planned_s == 300.0 and s.flown_s == 305.0
    assert len(s.stops) == 1
    st = s.stops[0]
    assert (st.node, st.arrive_s, st.soc_arrive, st.soc_depart, st.depart_s) == (
        "C", 101.0, 0.41, 0.9, 152.0)
    assert (st.planned_soc_arrive, st.planned_soc_depart) == (0.4, 0.9)
    assert s.events["leg_started"] == 2 and s.events["delivered"] == 1
    with FlightLog(tmp_path / "f2.jsonl") as log:
        log.write(events[0])
        log.write(Aborted(t=9.0, reason="link lost", cause="link", node=None, soc=0.7).to_json())
    assert summarize(tmp_path / "f2.jsonl").outcome == "link-lost"
    assert [x.id for x in list_logs(directory=tmp_path)] == ["f1", "f2"]
    assert json.loads(json.dumps(s.to_json()))["stops"][0]["node"] == "C"
