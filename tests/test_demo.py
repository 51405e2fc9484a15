"""tal-demo end to end (in-process): plans, decides, flies with a re-plan, records a bag."""
import os
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("rosbags")
from rosbags.highlevel import AnyReader  # noqa: E402

from tal_planner.ros.demo import record_topics, run  # noqa: E402


def test_demo_runs_and_records(tmp_path, capsys):
    out = run(["--out", str(tmp_path), "--lead", "70", "--rate", "3.5",
               "--domain-id", str(100 + (os.getpid() + 71) % 100)])
    text = capsys.readouterr().out
    assert "TAL demo summary" in text and "chosen site" in text and "failure -> decision" in text
    assert out["chosen"] in ("senegal", "spain") and out["report"]["inside"], out
    assert "in-flight re-plan   : " in text and "adopted" in text
    with AnyReader([Path(out["bag"])]) as reader:
        topics = {c.topic: c.msgcount for c in reader.connections}
    for t, _ in record_topics():
        assert t in topics
    for t in ("/clock", "/vehicle/state", "/abort/decision", "/abort/plan", "/abort/candidates", "/abort/readiness"):
        assert topics[t] > 0, t
    assert {k: v for k, v in topics.items() if v} == {k: v for k, v in out["counts"].items() if v}
