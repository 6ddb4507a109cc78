//! The three wires: ROS 1 native through roslibrust, rosbridge v2 JSON over a WebSocket, and
//! ROS 2 native over DDS (crate::ros2). Each publishes goals, stops, heartbeats and pose goals and feed every status message to
//! [`Shared`].

use std::sync::Arc;
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use roslibrust::ros1::{NodeHandle, Publisher};
use tokio::net::TcpStream;
use tokio::sync::Mutex;
use tokio::task::JoinHandle;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

use crate::backend::Shared;
use crate::config::{ResolvedTopics, RosConfig, Transport};
use crate::error::RosError;
use crate::msgs::{Header, JointStateMsg, PoseStamped, StdEmpty, StdString, now_stamp};
use crate::ros2::link::Ros2Link;
use crate::wire::GoalMessage;
use noir_robot::Pose;

/// ROS 1 publishers queue this many messages per subscriber connection.
const ROS1_QUEUE: usize = 8;

/// The ROS 2 type names rosbridge is told (rosbridge_server for ROS 2 resolves `pkg/msg/Type`).
const ROS2_STRING: &str = "std_msgs/msg/String";
const ROS2_EMPTY: &str = "std_msgs/msg/Empty";
const ROS2_HEADER: &str = "std_msgs/msg/Header";
const ROS2_POSE_STAMPED: &str = "geometry_msgs/msg/PoseStamped";
const ROS2_JOINT_STATE: &str = "sensor_msgs/msg/JointState";

type WsSink = futures_util::stream::SplitSink<WebSocketStream<MaybeTlsStream<TcpStream>>, Message>;

/// An open connection to the lab's ROS graph.
pub(crate) enum Link {
    Ros1(Ros1Link),
    Bridge(BridgeLink),
    // Boxed: its DDS entities make it several times the others' size.
    Ros2(Box<Ros2Link>),
}

impl std::fmt::Debug for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Link::Ros1(l) => write!(f, "Link::Ros1({})", l.master_uri),
            Link::Bridge(l) => write!(f, "Link::Rosbridge({})", l.url),
            Link::Ros2(l) => write!(f, "Link::{l:?}"),
        }
    }
}

pub(crate) struct Ros1Link {
    master_uri: String,
    // Kept alive: dropping the last handle shuts the node down.
    _node: NodeHandle,
    command: Publisher<StdString>,
    stop: Publisher<StdEmpty>,
    heartbeat: Publisher<Header>,
    pose: Option<Publisher<PoseStamped>>,
    reader: JoinHandle<()>,
    joint_reader: Option<JoinHandle<()>>,
}

pub(crate) struct BridgeLink {
    url: String,
    sink: Mutex<WsSink>,
    reader: JoinHandle<()>,
}

impl Drop for Link {
    fn drop(&mut self) {
        match self {
            Link::Ros1(l) => {
                l.reader.abort();
                if let Some(j) = &l.joint_reader {
                    j.abort();
                }
            }
            Link::Bridge(l) => l.reader.abort(),
            // Its own drop ends its tasks.
            Link::Ros2(_) => {}
        }
    }
}

fn topic_err(topic: &str, e: impl std::fmt::Display) -> RosError {
    RosError::Topic {
        topic: topic.to_owned(),
        message: e.to_string(),
    }
}

impl Link {
    /// Connects, advertises the outgoing topics and subscribes to the status topic.
    pub(crate) async fn connect(
        config: &RosConfig,
        topics: &ResolvedTopics,
        shared: Arc<Shared>,
    ) -> Result<Link, RosError> {
        let timeout = Duration::from_secs_f64(config.connect_timeout_s);
        match config.transport {
            Transport::Ros1 => Self::connect_ros1(config, topics, shared, timeout).await,
            Transport::Rosbridge => Self::connect_bridge(config, topics, shared, timeout).await,
            Transport::Ros2 => Ok(Link::Ros2(Box::new(
                Ros2Link::connect(config, topics, shared).await?,
            ))),
        }
    }

    async fn connect_ros1(
        config: &RosConfig,
        topics: &ResolvedTopics,
        shared: Arc<Shared>,
        timeout: Duration,
    ) -> Result<Link, RosError> {
        let uri = config.master_uri.clone();
        let connect_err = |message: String| RosError::Connect {
            uri: uri.clone(),
            message,
        };
        let node = tokio::time::timeout(timeout, NodeHandle::new(&uri, &config.node_name))
            .await
            .map_err(|_| connect_err(format!("no answer within {:.1} s", timeout.as_secs_f64())))?
            .map_err(|e| connect_err(e.to_string()))?;
        // Not latched: a latched goal would be replayed to a controller that (re)connects
        // later, which would then run a stale command.
        let command = node
            .advertise::<StdString>(&topics.command, ROS1_QUEUE, false)
            .await
            .map_err(|e| topic_err(&topics.command, e))?;
        let stop = node
            .advertise::<StdEmpty>(&topics.stop, ROS1_QUEUE, false)
            .await
            .map_err(|e| topic_err(&topics.stop, e))?;
        let heartbeat = node
            .advertise::<Header>(&topics.heartbeat, ROS1_QUEUE, false)
            .await
            .map_err(|e| topic_err(&topics.heartbeat, e))?;
        let pose = match &topics.pose_goal {
            Some(t) => Some(
                node.advertise::<PoseStamped>(t, ROS1_QUEUE, false)
                    .await
                    .map_err(|e| topic_err(t, e))?,
            ),
            None => None,
        };
        let mut sub = node
            .subscribe::<StdString>(&topics.status, ROS1_QUEUE)
            .await
            .map_err(|e| topic_err(&topics.status, e))?;
        let joint_reader = match &topics.joint_states {
            Some(t) => {
                let mut joints = node
                    .subscribe::<JointStateMsg>(t, ROS1_QUEUE)
                    .await
                    .map_err(|e| topic_err(t, e))?;
                let shared = shared.clone();
                let topic = t.clone();
                Some(tokio::spawn(async move {
                    while let Some(msg) = joints.next().await {
                        match msg {
                            Ok(m) => shared.on_joint_state(&m.name, &m.position, &m.velocity),
                            Err(e) => shared.record_error(RosError::BadMessage {
                                topic: topic.clone(),
                                message: e.to_string(),
                            }),
                        }
                    }
                }))
            }
            None => None,
        };
        let status_topic = topics.status.clone();
        let reader_uri = uri.clone();
        let reader = tokio::spawn(async move {
            while let Some(msg) = sub.next().await {
                match msg {
                    Ok(m) => shared.on_status_text(&status_topic, &m.data),
                    Err(e) => shared.record_error(RosError::BadMessage {
                        topic: status_topic.clone(),
                        message: e.to_string(),
                    }),
                }
            }
            shared.link_lost(RosError::Closed { uri: reader_uri });
        });
        Ok(Link::Ros1(Ros1Link {
            master_uri: uri,
            _node: node,
            command,
            stop,
            heartbeat,
            pose,
            reader,
            joint_reader,
        }))
    }

    async fn connect_bridge(
        config: &RosConfig,
        topics: &ResolvedTopics,
        shared: Arc<Shared>,
        timeout: Duration,
    ) -> Result<Link, RosError> {
        let url = config.rosbridge_url.clone();
        let connect_err = |message: String| RosError::Connect {
            uri: url.clone(),
            message,
        };
        let (ws, _) = tokio::time::timeout(timeout, tokio_tungstenite::connect_async(url.as_str()))
            .await
            .map_err(|_| connect_err(format!("no answer within {:.1} s", timeout.as_secs_f64())))?
            .map_err(|e| connect_err(e.to_string()))?;
        let (mut sink, mut stream) = ws.split();
        let mut ops = vec![
            serde_json::json!({"op": "advertise", "topic": topics.command, "type": ROS2_STRING}),
            serde_json::json!({"op": "advertise", "topic": topics.stop, "type": ROS2_EMPTY}),
            serde_json::json!({"op": "advertise", "topic": topics.heartbeat, "type": ROS2_HEADER}),
            serde_json::json!({"op": "subscribe", "topic": topics.status, "type": ROS2_STRING}),
        ];
        if let Some(t) = &topics.pose_goal {
            ops.push(serde_json::json!({"op": "advertise", "topic": t, "type": ROS2_POSE_STAMPED}));
        }
        if let Some(t) = &topics.joint_states {
            ops.push(serde_json::json!({"op": "subscribe", "topic": t, "type": ROS2_JOINT_STATE}));
        }
        for op in ops {
            sink.send(Message::text(op.to_string()))
                .await
                .map_err(|e| connect_err(e.to_string()))?;
        }
        let incoming = topics.clone();
        let reader_url = url.clone();
        let reader = tokio::spawn(async move {
            while let Some(frame) = stream.next().await {
                let text = match frame {
                    Ok(Message::Text(t)) => t,
                    Ok(Message::Close(_)) | Err(_) => break,
                    Ok(_) => continue,
                };
                shared.on_rosbridge_text(&incoming, text.as_str());
            }
            shared.link_lost(RosError::Closed { uri: reader_url });
        });
        Ok(Link::Bridge(BridgeLink {
            url,
            sink: Mutex::new(sink),
            reader,
        }))
    }

    /// The master URI or rosbridge URL.
    pub(crate) fn uri(&self) -> &str {
        match self {
            Link::Ros1(l) => &l.master_uri,
            Link::Bridge(l) => &l.url,
            Link::Ros2(l) => l.uri(),
        }
    }

    async fn bridge_publish(
        l: &BridgeLink,
        topic: &str,
        msg: serde_json::Value,
    ) -> Result<(), RosError> {
        let op = serde_json::json!({"op": "publish", "topic": topic, "msg": msg});
        l.sink
            .lock()
            .await
            .send(Message::text(op.to_string()))
            .await
            .map_err(|e| topic_err(topic, e))
    }

    /// One goal: JSON in `std_msgs/String` on ROS 1 and rosbridge, an action goal on ROS 2.
    pub(crate) async fn publish_command(
        &self,
        topic: &str,
        goal: &GoalMessage,
    ) -> Result<(), RosError> {
        let json = || {
            serde_json::to_string(goal).map_err(|e| RosError::BadMessage {
                topic: topic.into(),
                message: e.to_string(),
            })
        };
        match self {
            Link::Ros1(l) => l
                .command
                .publish(&StdString { data: json()? })
                .await
                .map_err(|e| topic_err(topic, e)),
            Link::Bridge(l) => {
                Self::bridge_publish(l, topic, serde_json::json!({ "data": json()? })).await
            }
            Link::Ros2(l) => l.send_goal(goal),
        }
    }

    /// A stop. ROS 1: queued at once like the heartbeat (ready on the first poll); rosbridge:
    /// may wait for the socket.
    pub(crate) async fn publish_stop(&self, topic: &str) -> Result<(), RosError> {
        match self {
            Link::Ros1(l) => l
                .stop
                .publish(&StdEmpty {})
                .await
                .map_err(|e| topic_err(topic, e)),
            Link::Bridge(l) => Self::bridge_publish(l, topic, serde_json::json!({})).await,
            Link::Ros2(l) => l.send_stop(),
        }
    }

    /// One heartbeat. ROS 1: queued for every subscriber connection without waiting (the
    /// future is ready at once), which `RosBackend`'s drop relies on for its stop too.
    pub(crate) async fn publish_heartbeat(
        &self,
        topic: &str,
        msg: &Header,
    ) -> Result<(), RosError> {
        match self {
            Link::Ros1(l) => l
                .heartbeat
                .publish(msg)
                .await
                .map_err(|e| topic_err(topic, e)),
            Link::Bridge(l) => Self::bridge_publish(l, topic, msg.to_ros2_json()).await,
            Link::Ros2(l) => l.publish_heartbeat(topic, msg),
        }
    }

    pub(crate) async fn publish_pose(
        &self,
        topic: &str,
        pose: &Pose,
        frame_id: &str,
        seq: u32,
    ) -> Result<(), RosError> {
        let msg = || PoseStamped::from_pose(pose, frame_id, seq, now_stamp());
        match self {
            Link::Ros1(l) => match &l.pose {
                Some(p) => p.publish(&msg()).await.map_err(|e| topic_err(topic, e)),
                None => Ok(()),
            },
            Link::Bridge(l) => Self::bridge_publish(l, topic, msg().to_ros2_json()).await,
            Link::Ros2(l) => l.publish_pose(topic, pose),
        }
    }
}
