"""An independent ROS 2 action client for `noir_msgs/action/Skill` over Eclipse Cyclone DDS (PyPI
`cyclonedds`), laid out as rclpy's client on rmw_cyclonedds, with no NOIR code: it checks NOIR's
ROS 2 controller (`noir robot-sim --middleware ros2`) from the other side. It publishes the
deadman heartbeat at 10 Hz, then:

1. asks for the result of a goal that does not exist (answered at once, status UNKNOWN: also how
   it knows the server hears it),
2. sends a pick of the cube and follows it to its result,
3. sends a reach and cancels it after the first feedback,
4. sends a goal for another robot (rejected),

and prints one JSON report on its last line. Usage: python ros2_skill_client.py [--namespace /noir]
"""

import argparse
import json
import math
import os
import sys
import threading
import time
import uuid as uuidlib

from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from ros2_types import *  # noqa: F403 (the message types and QoS of the peers)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--namespace", default="/noir")
    ap.add_argument("--action", default="skill")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0") or 0))
    a = ap.parse_args()
    dp = DomainParticipant(a.domain)
    base = a.namespace.rstrip("/") + "/" + a.action + "/_action/"
    guid = list(uuidlib.uuid4().bytes[:8])
    seq = [0]

    def client(name, req, resp):
        w = DataWriter(dp, Topic(dp, "rq" + base + name + "Request", req, qos=SERVICE_QOS),
                       qos=SERVICE_QOS)
        r = DataReader(dp, Topic(dp, "rr" + base + name + "Reply", resp, qos=SERVICE_QOS),
                       qos=SERVICE_QOS)
        return w, r

    goal_w, goal_r = client("send_goal", SendGoalRequest, SendGoalResponse)
    cancel_w, cancel_r = client("cancel_goal", CancelRequest, CancelResponse)
    result_w, result_r = client("get_result", GetResultRequest, GetResultResponse)
    feedback = DataReader(dp, Topic(dp, "rt" + base + "feedback", FeedbackMessage, qos=SERVICE_QOS),
                          qos=SERVICE_QOS)
    hb = DataWriter(dp, Topic(dp, "rt" + a.namespace.rstrip("/") + "/heartbeat", Header,
                              qos=BEST_EFFORT_QOS), qos=BEST_EFFORT_QOS)
    stop_beats = threading.Event()

    def beat():
        while not stop_beats.is_set():
            hb.write(Header(now(), "cyclonedds-client"))
            time.sleep(0.1)

    threading.Thread(target=beat, daemon=True).start()

    def call(writer, reader, make, timeout_s=5.0, resend_s=None):
        """Sends a request (again every resend_s until answered) and returns the reply."""
        seq[0] += 1
        sq = list(seq[0].to_bytes(8, "little"))
        t0 = time.monotonic()
        sent = None
        while time.monotonic() - t0 < timeout_s:
            if sent is None or (resend_s and time.monotonic() - sent > resend_s):
                writer.write(make(guid, sq))
                sent = time.monotonic()
            for s in valid(reader, 10):
                if list(s.rq_guid) == guid and list(s.rq_seq) == sq:
                    return s
            time.sleep(0.005)
        raise SystemExit(f"no reply on {type(writer).__name__} within {timeout_s} s")

    report = {}
    unknown = call(result_w, result_r,
                   lambda g, q: GetResultRequest(g, q, UUID(list(uuidlib.uuid4().bytes))),
                   timeout_s=20.0, resend_s=0.1)
    report["unknown_result"] = {"status": unknown.status}

    def send(skill, robot="franka", position=(0, 0, 0), rpy=(0, 0, 0), orientation=""):
        gid = UUID(list(uuidlib.uuid4().bytes))
        goal = SkillGoal(skill, robot, Point(*position), Point(*rpy), orientation, "", "", "")
        r = call(goal_w, goal_r, lambda g, q: SendGoalRequest(g, q, gid, goal))
        return gid, r.accepted

    def follow(gid, cancel_after_feedback=False):
        seq[0] += 1
        sq = list(seq[0].to_bytes(8, "little"))
        result_w.write(GetResultRequest(guid, sq, gid))
        n_feedback, cancel = 0, None
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120:
            for f in valid(feedback, 50):
                if list(f.goal_id.uuid) == list(gid.uuid):
                    n_feedback += 1
            if cancel_after_feedback and cancel is None and n_feedback >= 1:
                c = call(cancel_w, cancel_r,
                         lambda g, q: CancelRequest(g, q, GoalInfo(gid, Time(0, 0))))
                cancel = {"return_code": c.return_code, "canceling": len(c.goals_canceling)}
            for s in valid(result_r, 10):
                if list(s.rq_guid) == guid and list(s.rq_seq) == sq:
                    return {"status": s.status, "held_object": s.result.held_object,
                            "reason": s.result.reason, "feedback": n_feedback, "cancel": cancel}
            time.sleep(0.005)
        raise SystemExit("no result within 120 s")

    gid, ok = send("picking", position=(0.5, 0.0, 0.02), orientation="top_down")
    report["pick"] = {"accepted": ok, **follow(gid)}
    gid, ok = send("reaching", position=(0.4, -0.3, 0.35), rpy=(math.pi, 0.0, 0.0))
    r = follow(gid, cancel_after_feedback=True)
    report["cancel"] = {"accepted": ok, "status": r["status"], "reason": r["reason"],
                        **(r["cancel"] or {"return_code": None})}
    _, ok = send("picking", robot="tiago", position=(0.5, 0.0, 0.02), orientation="top_down")
    report["bad_robot"] = {"accepted": ok}
    stop_beats.set()
    print(json.dumps(report), flush=True)


if __name__ == "__main__":
    sys.exit(main())
