"""The runner's behaviour is pinned: the corpus of seeded flights replays identically.

``tests/data/runner_corpus.json`` was recorded (``python -m tests.helpers_corpus --write``)
before the runner was split into its modules; every flight must still have the same outcome,
stops, SoC and events, down to a digest of every progress report.
"""

from __future__ import annotations

import json

import pytest

from tests.helpers_corpus import CORPUS, Case, cases, fly_case, summarise

RECORDED = json.loads(CORPUS.read_text())


def test_the_corpus_covers_every_case() -> None:
    assert sorted(RECORDED) == sorted(c.name for c in cases())


@pytest.mark.parametrize("case", cases(), ids=lambda c: c.name)
def test_a_corpus_flight_replays_identically(case: Case) -> None:
    want = RECORDED[case.name]
    got = summarise(fly_case(case))
    assert got["outcome"] == want["outcome"]
    assert len(got["events"]) == len(want["events"])
    for i, (g, w) in enumerate(zip(got["events"], want["events"], strict=True)):
        assert g == w, (i, g, w)
    assert got["counts"] == want["counts"]
    assert got["digest"] == want["digest"]
