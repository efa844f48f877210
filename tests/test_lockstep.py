"""Lockstep over DDS: a late answer never shifts the sim's actions by a step
(docs/hardening.md, "A lost command is answered again, a late one is not taken twice")."""

from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from sensor_msgs.msg import Image

from orbit_msgs_py import codecs
from orbit_msgs_py.contract import TOPICS
from orbit_msgs_py.runtime import StepAnswer
from tests.test_graph import START_TIMEOUT, record

STEPS = 6
LATE_STEP = 2
RESEND_S = 0.3
LATE_S = 1.0
"""How late the first answer to step ``LATE_STEP`` is: the sim publishes that step again
(about three times) meanwhile."""


def answer_of(k: int) -> np.ndarray:
    """A distinct command per step, within the velocity limits."""
    return np.array([0.1 * (k + 1), 0.05 * k, -0.02 * k])


@pytest.mark.parametrize("resends", ["step_answer", "always"])
def test_a_late_first_answer_shifts_no_action(tmp_path: Path, procs, ros, resends: str) -> None:
    """A responder answers step 2 after 1 s (lockstep_resend 0.3 s) and then sees the step's
    re-publications. With StepAnswer (what the nodes use) it re-sends nothing
    at the first, the answer having been acknowledged; with "always" (each re-publication
    answered again, as the nodes did before) it re-sends at every one. The sim holds every
    copy and drops it: the action it records for step k + 1 is the answer to step k."""
    answer = StepAnswer(ros.node.create_publisher(Twist, "/cmd_vel", TOPICS["cmd_vel"].qos))
    stamps: list[int] = []
    copies: list[int] = []
    repeats: list[int] = []

    def on_image(msg: Image) -> None:
        ns = codecs.stamp_ns(msg)
        if ns == answer.ns:
            repeats.append(ns)
            if resends == "always":
                answer.publish(ns, answer.msg)
            if resends == "always" or answer.resend(ns):
                copies.append(ns)
            return
        stamps.append(ns)
        if len(stamps) - 1 == LATE_STEP:
            time.sleep(LATE_S)
        answer.publish(ns, codecs.encode_twist(answer_of(len(stamps) - 1)))

    ros.node.create_subscription(Image, TOPICS["image"].absolute, on_image, TOPICS["image"].qos)
    infos = record(ros, DiagnosticArray, TOPICS["step_info"].absolute, TOPICS["step_info"].qos)
    summary = tmp_path / "summary.json"
    sim = procs.node("orbit_sim.node", "-p", "mode:=lockstep", "-p", "start:=0,0",
                     "-p", f"lockstep_resend:={RESEND_S}", "-p", "wait_for_subscribers:=1",
                     "-p", f"max_steps:={STEPS}", "-p", f"summary_path:={summary}")
    assert ros.spin_until(lambda: sim.poll() is not None, START_TIMEOUT), procs.output(sim)
    ros.spin_for(0.3)
    code, out = procs.wait(sim, 5)
    assert code == 0, out
    run = json.loads(summary.read_text())
    assert run["steps"] == STEPS
    assert "publishing it again" in out  # the late step went out again
    first = 1 if resends == "step_answer" else 0  # StepAnswer: none at the first re-publication
    assert Counter(copies) == +Counter({ns: n - first for ns, n in Counter(repeats).items()})
    assert Counter(repeats)[stamps[LATE_STEP]] >= 1
    assert run["duplicate_cmds"] == len(copies), out
    by_stamp = {codecs.stamp_ns(m): codecs.decode_step_info(m) for _, m in infos}
    recorded = {info["step"]: [info[f"action_{a}"] for a in "xyz"]
                for info in by_stamp.values() if info["step"] > 0}
    assert sorted(recorded) == list(range(1, STEPS + 1)), out
    for step, action in recorded.items():
        np.testing.assert_allclose(action, answer_of(step - 1), err_msg=f"step {step}")
