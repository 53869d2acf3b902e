//! Whether a topic this node publishes is really being received: some subscriber holds a connection
//! from this node.
//!
//! roslibrust's `Publisher::has_connected_clients` cannot say: it counts the receivers of the
//! publication's internal channel, and the publication's own connection-accepting task always holds one,
//! so it is true from `advertise` on, before any subscriber has connected. The ROS 1 APIs answer
//! instead, as `rosnode info` does:
//!
//! ```text
//!   master  getSystemState       -> the nodes subscribed to the topic (registration only)
//!   master  lookupNode(node)     -> each one's XML-RPC server
//!   node    getBusInfo           -> its connections: an inbound ("i") one on the topic whose
//!                                   publisher is this node's URI means it receives our messages
//! ```
//!
//! rosjava (`iiwa_stack`'s side) lists a subscriber connection once its TCP link to the publisher is
//! up; rospy lists it when the connection is requested, just before the link comes up; roscpp once it
//! is connected. A caller that must not lose the first messages therefore still waits a few periods
//! after the connection first shows.

use std::time::Duration;

use serde_xmlrpc::Value;

/// How long one XML-RPC call may take before the check counts as failed.
const CALL_TIMEOUT: Duration = Duration::from_secs(1);

/// The slave and master API calls this module makes, on one HTTP client.
pub(crate) struct BusProbe {
    http: reqwest::Client,
    master_uri: String,
    caller_id: String,
    /// This node's XML-RPC URI, as the master hands it to subscribers.
    own_uri: String,
}

impl BusProbe {
    /// A probe for node `caller_id`, reachable at `own_uri`, registered with `master_uri`.
    pub fn new(master_uri: &str, caller_id: &str, own_uri: &str) -> Result<Self, String> {
        let http = reqwest::Client::builder()
            .timeout(CALL_TIMEOUT)
            .build()
            .map_err(|e| format!("cannot build an HTTP client: {e}"))?;
        Ok(Self {
            http,
            master_uri: master_uri.to_string(),
            caller_id: caller_id.to_string(),
            own_uri: own_uri.to_string(),
        })
    }

    /// Whether some node subscribed to `topic` has a connection from this node, or why that could not
    /// be found out (the master unreachable). A subscriber whose server does not answer (a crashed node
    /// the master still lists) counts as not connected.
    pub async fn topic_received(&self, topic: &str) -> Result<bool, String> {
        let state: Vec<Vec<(String, Vec<String>)>> = self
            .call(
                &self.master_uri,
                "getSystemState",
                vec![self.caller_id.clone().into()],
            )
            .await
            .map_err(|e| format!("the master's getSystemState: {e}"))?;
        // Publishers, subscribers, services, in that order.
        let subscribers = state
            .get(1)
            .and_then(|subs| subs.iter().find(|(t, _)| t == topic))
            .map(|(_, nodes)| nodes.as_slice())
            .unwrap_or_default();
        for node in subscribers {
            let Ok(uri) = self
                .call::<String>(
                    &self.master_uri,
                    "lookupNode",
                    vec![self.caller_id.clone().into(), node.clone().into()],
                )
                .await
            else {
                continue;
            };
            let Ok(connections) = self
                .call::<Vec<Vec<Value>>>(&uri, "getBusInfo", vec![self.caller_id.clone().into()])
                .await
            else {
                continue;
            };
            if connections.iter().any(|c| inbound_from(c, topic, &self.own_uri)) {
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// One XML-RPC call of the ROS APIs, answered `(code, status message, value)`; `code` 1 is success.
    async fn call<T: serde::de::DeserializeOwned>(
        &self,
        uri: &str,
        method: &str,
        params: Vec<Value>,
    ) -> Result<T, String> {
        let body = serde_xmlrpc::request_to_string(method, params).map_err(|e| e.to_string())?;
        let text = self
            .http
            .post(uri)
            .body(body)
            .send()
            .await
            .map_err(|e| e.to_string())?
            .text()
            .await
            .map_err(|e| e.to_string())?;
        let (code, message, value) =
            serde_xmlrpc::response_from_str::<(i32, String, T)>(&text).map_err(|e| e.to_string())?;
        if code != 1 {
            return Err(format!("{method} answered {code}: {message}"));
        }
        Ok(value)
    }
}

/// Whether one `getBusInfo` entry, `[id, destination, direction, transport, topic, ...]`, is an inbound
/// connection on `topic` from the publisher at `publisher_uri`. rospy gives the id as an integer,
/// rosjava as a string; a URI may or may not end in `/`.
fn inbound_from(entry: &[Value], topic: &str, publisher_uri: &str) -> bool {
    let text = |i: usize| match entry.get(i) {
        Some(Value::String(s)) => Some(s.as_str()),
        _ => None,
    };
    let same_uri = |a: &str, b: &str| a.trim_end_matches('/') == b.trim_end_matches('/');
    text(2) == Some("i") && text(4) == Some(topic) && text(1).is_some_and(|d| same_uri(d, publisher_uri))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(id: Value, destination: &str, direction: &str, topic: &str) -> Vec<Value> {
        vec![
            id,
            destination.into(),
            direction.into(),
            "TCPROS".into(),
            topic.into(),
        ]
    }

    #[test]
    fn an_inbound_connection_from_this_node_is_recognised_in_either_clients_form() {
        let ours = "http://127.0.0.1:40123";
        let topic = "/iiwa/command/CartesianPose";
        // rospy: integer id, the URI the master handed out.
        assert!(inbound_from(&entry(Value::Int(3), ours, "i", topic), topic, ours));
        // rosjava: string id, java.net.URI's rendering with a trailing slash.
        assert!(inbound_from(
            &entry("0".into(), "http://127.0.0.1:40123/", "i", topic),
            topic,
            ours
        ));
        // Another publisher, another topic, or the node's own outbound connection do not count.
        assert!(!inbound_from(
            &entry(Value::Int(3), "http://127.0.0.1:40124", "i", topic),
            topic,
            ours
        ));
        assert!(!inbound_from(
            &entry(Value::Int(3), ours, "i", "/iiwa/command/CartesianPoseLin"),
            topic,
            ours
        ));
        assert!(!inbound_from(
            &entry(Value::Int(3), ours, "o", topic),
            topic,
            ours
        ));
        assert!(!inbound_from(&[Value::Int(3)], topic, ours));
    }
}
