"""A lab's robot controller as an independent ROS 2 peer: Eclipse Cyclone DDS (PyPI `cyclonedds`),
no ROS install and no NOIR code. It serves `noir_msgs/action/Skill` the way rclcpp's action server
does on rmw_cyclonedds (services carry the 16-byte request header before the payload), follows the
deadman heartbeat, and prints one JSON line per event on stdout for the test to check.

A goal runs `--waypoints` steps of `--step-s` each, with feedback; a cancel stops it at once
(result CANCELED, outcome INTERRUPTED); a heartbeat gap over `--deadman-s` while a goal runs stops
it too (result ABORTED status, outcome INTERRUPTED, reason "deadman: ..."). A goal for another
robot or an unknown skill is rejected. Exits on stdin EOF.

Usage: python ros2_skill_server.py --robot franka [--namespace /noir] [--domain 0]
"""

import argparse
import json
import os
import select
import sys
import time
import uuid as uuidlib
from dataclasses import dataclass, field

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.internal import InvalidSample
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, int8, int32, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


def valid(reader, N):
    """The samples with data (a disposed or unregistered instance comes as an InvalidSample)."""
    return [s for s in reader.take(N=N) if not isinstance(s, InvalidSample)]


def say(**event):
    print(json.dumps(event), flush=True)


# --- the ROS 2 types, by their DDS names -------------------------------------------------------
@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


def now():
    t = time.time()
    return Time(int(t), int((t % 1) * 1e9))


@dataclass
class UUID(IdlStruct, typename="unique_identifier_msgs::msg::dds_::UUID_"):
    uuid: array[uint8, 16] = field(default_factory=lambda: [0] * 16)


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class SkillGoal(IdlStruct, typename="noir_msgs::action::dds_::Skill_Goal_"):
    skill: str = ""
    robot: str = ""
    position: Point = field(default_factory=Point)
    rpy: Point = field(default_factory=Point)
    orientation: str = ""
    direction: str = ""
    object_id: str = ""
    pose_id: str = ""


@dataclass
class SkillResult(IdlStruct, typename="noir_msgs::action::dds_::Skill_Result_"):
    outcome: uint8 = 0
    held_object: str = ""
    waypoint: uint32 = 0
    reason: str = ""


@dataclass
class SkillFeedback(IdlStruct, typename="noir_msgs::action::dds_::Skill_Feedback_"):
    waypoint: uint32 = 0
    n_waypoints: uint32 = 0


# rmw_cyclonedds puts {client guid (last 8 bytes), sequence number} before every request and
# copies it into the reply: kept here as two opaque 8-byte fields and echoed as received.
@dataclass
class SendGoalRequest(IdlStruct, typename="noir_msgs::action::dds_::Skill_SendGoal_Request_"):
    rq_guid: array[uint8, 8]
    rq_seq: array[uint8, 8]
    goal_id: UUID
    goal: SkillGoal


@dataclass
class SendGoalResponse(IdlStruct, typename="noir_msgs::action::dds_::Skill_SendGoal_Response_"):
    rq_guid: array[uint8, 8]
    rq_seq: array[uint8, 8]
    accepted: bool
    stamp: Time


@dataclass
class GetResultRequest(IdlStruct, typename="noir_msgs::action::dds_::Skill_GetResult_Request_"):
    rq_guid: array[uint8, 8]
    rq_seq: array[uint8, 8]
    goal_id: UUID


@dataclass
class GetResultResponse(IdlStruct, typename="noir_msgs::action::dds_::Skill_GetResult_Response_"):
    rq_guid: array[uint8, 8]
    rq_seq: array[uint8, 8]
    status: int8
    result: SkillResult


@dataclass
class FeedbackMessage(IdlStruct, typename="noir_msgs::action::dds_::Skill_FeedbackMessage_"):
    goal_id: UUID
    feedback: SkillFeedback


@dataclass
class GoalInfo(IdlStruct, typename="action_msgs::msg::dds_::GoalInfo_"):
    goal_id: UUID = field(default_factory=UUID)
    stamp: Time = field(default_factory=Time)


@dataclass
class GoalStatus(IdlStruct, typename="action_msgs::msg::dds_::GoalStatus_"):
    goal_info: GoalInfo = field(default_factory=GoalInfo)
    status: int8 = 0


@dataclass
class GoalStatusArray(IdlStruct, typename="action_msgs::msg::dds_::GoalStatusArray_"):
    status_list: sequence[GoalStatus] = field(default_factory=list)


@dataclass
class CancelRequest(IdlStruct, typename="action_msgs::srv::dds_::CancelGoal_Request_"):
    rq_guid: array[uint8, 8]
    rq_seq: array[uint8, 8]
    goal_info: GoalInfo


@dataclass
class CancelResponse(IdlStruct, typename="action_msgs::srv::dds_::CancelGoal_Response_"):
    rq_guid: array[uint8, 8]
    rq_seq: array[uint8, 8]
    return_code: int8
    goals_canceling: sequence[GoalInfo]


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


# action_msgs/GoalStatus values.
ACCEPTED, EXECUTING, CANCELING, SUCCEEDED, CANCELED, ABORTED = 1, 2, 3, 4, 5, 6
OUTCOME_DONE, OUTCOME_INTERRUPTED, OUTCOME_ABORTED = 1, 2, 3
SKILLS = {
    "reaching", "picking", "placing", "pushing", "wiping", "drawing", "pouring", "pulling",
    "grating", "navigating", "picking_by_id", "placing_by_id", "pouring_by_id", "dropping",
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--robot", default="franka")
    ap.add_argument("--namespace", default="/noir")
    ap.add_argument("--action", default="skill")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0") or 0))
    ap.add_argument("--waypoints", type=int, default=10)
    ap.add_argument("--step-s", type=float, default=0.1)
    ap.add_argument("--deadman-s", type=float, default=0.3)
    a = ap.parse_args()

    dp = DomainParticipant(a.domain)
    xcdr1 = Policy.DataRepresentation(use_cdrv0_representation=True)
    svc = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.Durability.Volatile,
              Policy.History.KeepLast(10), xcdr1)
    latched = Qos(Policy.Reliability.Reliable(duration(seconds=1)),
                  Policy.Durability.TransientLocal, Policy.History.KeepLast(1), xcdr1)
    best_effort = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(1), xcdr1)
    base = a.namespace.rstrip("/") + "/" + a.action + "/_action/"

    def service(name, req, resp):
        rq = DataReader(dp, Topic(dp, "rq" + base + name + "Request", req, qos=svc), qos=svc)
        rr = DataWriter(dp, Topic(dp, "rr" + base + name + "Reply", resp, qos=svc), qos=svc)
        return rq, rr

    goal_rq, goal_rr = service("send_goal", SendGoalRequest, SendGoalResponse)
    cancel_rq, cancel_rr = service("cancel_goal", CancelRequest, CancelResponse)
    result_rq, result_rr = service("get_result", GetResultRequest, GetResultResponse)
    feedback = DataWriter(dp, Topic(dp, "rt" + base + "feedback", FeedbackMessage, qos=svc), qos=svc)
    status_w = DataWriter(dp, Topic(dp, "rt" + base + "status", GoalStatusArray, qos=latched),
                          qos=latched)
    hb_topic = "rt" + a.namespace.rstrip("/") + "/heartbeat"
    heartbeat = DataReader(dp, Topic(dp, hb_topic, Header, qos=best_effort), qos=best_effort)

    goals = {}  # uuid bytes -> dict(state, waypoint, next_t, stamp, result, waiting)
    last_hb = None
    n_hb = 0
    say(event="ready", namespace=a.namespace, domain=a.domain)

    def publish_status():
        status_w.write(GoalStatusArray([
            GoalStatus(GoalInfo(UUID(list(k)), g["stamp"]), g["state"]) for k, g in goals.items()
        ]))

    def finish(key, state, outcome, reason=""):
        g = goals[key]
        g["state"] = state
        g["result"] = SkillResult(outcome, g.get("held", ""), g["waypoint"], reason)
        publish_status()
        for (guid, seq) in g["waiting"]:
            result_rr.write(GetResultResponse(guid, seq, state, g["result"]))
        g["waiting"] = []
        say(event="ended", goal=str(uuidlib.UUID(bytes=bytes(key))), state=state,
            outcome=outcome, waypoint=g["waypoint"], reason=reason)

    while True:
        r, _, _ = select.select([sys.stdin], [], [], 0.005)
        if r and not sys.stdin.readline():
            say(event="bye", heartbeats=n_hb)
            return
        t = time.monotonic()
        for s in valid(heartbeat, N=100):
            if last_hb is None:
                say(event="heartbeat", frame_id=s.frame_id)
            last_hb = t
            n_hb += 1
        for s in valid(goal_rq, N=10):
            key = bytes(s.goal_id.uuid)
            gl = s.goal
            ok = gl.robot == a.robot and gl.skill in SKILLS and key not in goals
            say(event="goal", goal=str(uuidlib.UUID(bytes=key)), accepted=ok, skill=gl.skill,
                robot=gl.robot, position=[gl.position.x, gl.position.y, gl.position.z],
                rpy=[gl.rpy.x, gl.rpy.y, gl.rpy.z], orientation=gl.orientation,
                direction=gl.direction, object_id=gl.object_id, pose_id=gl.pose_id)
            goal_rr.write(SendGoalResponse(s.rq_guid, s.rq_seq, ok, now()))
            if ok:
                goals[key] = dict(state=EXECUTING, waypoint=0, next_t=t + a.step_s, stamp=now(),
                                  result=None, waiting=[],
                                  held=gl.object_id if gl.skill.startswith("picking") else "")
                publish_status()
        for s in valid(cancel_rq, N=10):
            want = bytes(s.goal_info.goal_id.uuid)
            running = [k for k, g in goals.items() if g["state"] == EXECUTING]
            hit = running if want == bytes(16) else [k for k in running if k == want]
            say(event="cancel", goal=str(uuidlib.UUID(bytes=want)), canceling=len(hit))
            cancel_rr.write(CancelResponse(s.rq_guid, s.rq_seq, 0 if hit else 2,
                                           [GoalInfo(UUID(list(k)), goals[k]["stamp"]) for k in hit]))
            for k in hit:
                finish(k, CANCELED, OUTCOME_INTERRUPTED, "cancel requested")
        for s in valid(result_rq, N=10):
            key = bytes(s.goal_id.uuid)
            g = goals.get(key)
            if g is None:
                result_rr.write(GetResultResponse(s.rq_guid, s.rq_seq, 0, SkillResult()))
            elif g["result"] is not None:
                result_rr.write(GetResultResponse(s.rq_guid, s.rq_seq, g["state"], g["result"]))
            else:
                g["waiting"].append((s.rq_guid, s.rq_seq))
        for k, g in list(goals.items()):
            if g["state"] != EXECUTING:
                continue
            gap = None if last_hb is None else t - last_hb
            if gap is None or gap > a.deadman_s:
                ms = "never" if gap is None else f"{gap * 1e3:.0f} ms"
                finish(k, ABORTED, OUTCOME_INTERRUPTED, f"deadman: no heartbeat for {ms}")
                continue
            if t >= g["next_t"]:
                g["waypoint"] += 1
                g["next_t"] += a.step_s
                feedback.write(FeedbackMessage(UUID(list(k)), SkillFeedback(g["waypoint"], a.waypoints)))
                if g["waypoint"] >= a.waypoints:
                    finish(k, SUCCEEDED, OUTCOME_DONE)


if __name__ == "__main__":
    main()
