"""The ROS 2 types of the test peers, by their DDS names (`pkg::msg::dds_::Type_`), written from
the ROS 2 interface definitions (builtin_interfaces, unique_identifier_msgs, geometry_msgs,
std_msgs, action_msgs) and server/ros/interfaces/noir_msgs/action/Skill.action, with no NOIR code.
Service requests and replies carry rmw_cyclonedds's 16-byte header (the client's GUID half and a
sequence number) before the payload, here two opaque 8-byte fields."""

import time
from dataclasses import dataclass, field

from cyclonedds.core import Policy, Qos
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, int8, int32, sequence, uint8, uint32
from cyclonedds.internal import InvalidSample
from cyclonedds.util import duration


def valid(reader, N):
    """The samples with data (a disposed or unregistered instance comes as an InvalidSample)."""
    return [s for s in reader.take(N=N) if not isinstance(s, InvalidSample)]


XCDR1 = Policy.DataRepresentation(use_cdrv0_representation=True)
SERVICE_QOS = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.Durability.Volatile,
                  Policy.History.KeepLast(10), XCDR1)
LATCHED_QOS = Qos(Policy.Reliability.Reliable(duration(seconds=1)),
                  Policy.Durability.TransientLocal, Policy.History.KeepLast(1), XCDR1)
BEST_EFFORT_QOS = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(1), XCDR1)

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


