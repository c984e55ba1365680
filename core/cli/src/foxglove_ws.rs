//! A Foxglove WebSocket server, read-only: the part of the protocol
//! (github.com/foxglove/ws-protocol, `docs/spec.md`) that streams channels to viewers —
//! `serverInfo` and `advertise` on connecting, `subscribe` / `unsubscribe` from the client,
//! binary Message Data (opcode 1: subscription id, receive time [ns], payload) to it.
//!
//! Written here rather than taken from the `foxglove` crate: that crate's server accepts only
//! the subprotocol `foxglove.sdk.v1`, and refuses (HTTP 400) a client that asks for the
//! published specification's `foxglove.websocket.v1` — Lichtblick, older Foxglove releases,
//! and any client written from the specification. This one accepts either and answers with
//! the one asked for. It declares no capability: no client can publish, call a service or set
//! a parameter through it, so nothing that reaches it can move the arm.
//!
//! One thread polls it (nonblocking sockets); a client that reads slower than the channels
//! are written loses messages (counted) rather than growing the server's memory or slowing
//! anything else.

use std::collections::BTreeMap;
use std::io::ErrorKind;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::time::Duration;

use serde_json::{Value, json};
use tungstenite::handshake::server::{Request, Response};
use tungstenite::protocol::WebSocketConfig;
use tungstenite::{Message, WebSocket};

/// The subprotocols served, the specification's first.
pub const SUBPROTOCOLS: [&str; 2] = ["foxglove.websocket.v1", "foxglove.sdk.v1"];
/// The bytes a client may have waiting to be sent before its messages are dropped.
const MAX_BACKLOG_BYTES: usize = 8 << 20;
/// The most clients at once.
const MAX_CLIENTS: usize = 16;

/// One channel as advertised.
#[derive(Debug, Clone)]
pub struct ChannelAd {
    /// Its id.
    pub id: u32,
    /// Its topic.
    pub topic: String,
    /// Message encoding (`json`).
    pub encoding: String,
    /// Schema name.
    pub schema_name: String,
    /// Schema text.
    pub schema: String,
    /// Schema encoding (`jsonschema`).
    pub schema_encoding: String,
}

struct Client {
    socket: WebSocket<TcpStream>,
    peer: SocketAddr,
    /// Subscription id per channel id.
    subscriptions: BTreeMap<u32, u32>,
    /// Channels subscribed since the last [`Server::welcome`].
    fresh: Vec<u32>,
}

/// The server: its listener, its clients, its channels.
pub struct Server {
    listener: TcpListener,
    name: String,
    channels: Vec<ChannelAd>,
    clients: Vec<Client>,
    /// Messages not sent to a client that was behind.
    pub dropped: u64,
    /// Messages sent.
    pub sent: u64,
}

/// What happened to the clients in one [`Server::poll`], for the command to say.
#[derive(Debug, Default)]
pub struct Happened {
    /// Clients that connected (their address).
    pub connected: Vec<SocketAddr>,
    /// Clients that left, and why.
    pub left: Vec<(SocketAddr, String)>,
}

impl Server {
    /// Listens on `addr`, serving `channels` as `name`.
    pub fn bind(addr: SocketAddr, name: &str, channels: Vec<ChannelAd>) -> std::io::Result<Server> {
        let listener = TcpListener::bind(addr)?;
        listener.set_nonblocking(true)?;
        Ok(Server {
            listener,
            name: name.to_string(),
            channels,
            clients: Vec::new(),
            dropped: 0,
            sent: 0,
        })
    }

    /// Where it listens.
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.listener.local_addr()
    }

    /// Whether any client subscribes to channel `id` (what is not watched need not be made).
    pub fn wanted(&self, id: u32) -> bool {
        self.clients
            .iter()
            .any(|c| c.subscriptions.contains_key(&id))
    }

    /// Accepts new clients and reads what the connected ones sent.
    pub fn poll(&mut self) -> Happened {
        let mut happened = Happened::default();
        while let Ok((stream, peer)) = self.listener.accept() {
            if self.clients.len() >= MAX_CLIENTS {
                continue; // dropped: the connection closes
            }
            match self.handshake(stream) {
                Ok(mut socket) => {
                    let greeted = self.greet(&mut socket);
                    match greeted {
                        Ok(()) => {
                            happened.connected.push(peer);
                            self.clients.push(Client {
                                socket,
                                peer,
                                subscriptions: BTreeMap::new(),
                                fresh: Vec::new(),
                            });
                        }
                        Err(e) => happened.left.push((peer, e.to_string())),
                    }
                }
                Err(why) => happened.left.push((peer, why)),
            }
        }
        let mut k = 0;
        while k < self.clients.len() {
            match self.read_client(k) {
                Ok(()) => k += 1,
                Err(why) => {
                    let c = self.clients.remove(k);
                    happened.left.push((c.peer, why));
                }
            }
        }
        happened
    }

    fn handshake(&self, stream: TcpStream) -> Result<WebSocket<TcpStream>, String> {
        // The handshake blocks, briefly; then the socket is polled.
        stream.set_nonblocking(false).map_err(|e| e.to_string())?;
        stream
            .set_read_timeout(Some(Duration::from_secs(1)))
            .map_err(|e| e.to_string())?;
        let choose = |req: &Request, mut res: Response| {
            let asked: Vec<String> = req
                .headers()
                .get_all("sec-websocket-protocol")
                .iter()
                .filter_map(|h| h.to_str().ok())
                .flat_map(|h| h.split(',').map(|p| p.trim().to_string()))
                .collect();
            match SUBPROTOCOLS.iter().find(|p| asked.iter().any(|a| a == *p)) {
                Some(p) => {
                    res.headers_mut()
                        .insert("sec-websocket-protocol", p.parse().expect("a header value"));
                    Ok(res)
                }
                None => Err(tungstenite::http::Response::builder()
                    .status(400)
                    .body(Some(format!(
                        "ask for the subprotocol {} (or {})",
                        SUBPROTOCOLS[0], SUBPROTOCOLS[1]
                    )))
                    .expect("a response")),
            }
        };
        let config = WebSocketConfig::default().max_write_buffer_size(MAX_BACKLOG_BYTES);
        let socket = tungstenite::accept_hdr_with_config(stream, choose, Some(config))
            .map_err(|e| format!("the WebSocket handshake failed: {e}"))?;
        socket
            .get_ref()
            .set_nonblocking(true)
            .map_err(|e| e.to_string())?;
        let _ = socket.get_ref().set_nodelay(true);
        Ok(socket)
    }

    fn greet(&self, socket: &mut WebSocket<TcpStream>) -> tungstenite::Result<()> {
        let info = json!({
            "op": "serverInfo",
            "name": self.name,
            "capabilities": [],
            "metadata": {},
        });
        let ads: Vec<Value> = self
            .channels
            .iter()
            .map(|c| {
                json!({
                    "id": c.id, "topic": c.topic, "encoding": c.encoding,
                    "schemaName": c.schema_name, "schema": c.schema, "schemaEncoding": c.schema_encoding,
                })
            })
            .collect();
        let advertise = json!({ "op": "advertise", "channels": ads });
        for m in [info, advertise] {
            match socket.send(Message::text(m.to_string())) {
                Ok(()) => {}
                Err(tungstenite::Error::Io(e)) if e.kind() == ErrorKind::WouldBlock => {}
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }

    /// Reads client `k`'s messages; `Err` when it left or broke the protocol.
    fn read_client(&mut self, k: usize) -> Result<(), String> {
        loop {
            let c = &mut self.clients[k];
            let message = match c.socket.read() {
                Ok(m) => m,
                Err(tungstenite::Error::Io(e)) if e.kind() == ErrorKind::WouldBlock => {
                    // Also sends what waits (pongs, a backlog).
                    return match c.socket.flush() {
                        Ok(()) => Ok(()),
                        Err(tungstenite::Error::Io(e)) if e.kind() == ErrorKind::WouldBlock => {
                            Ok(())
                        }
                        Err(e) => Err(e.to_string()),
                    };
                }
                Err(tungstenite::Error::ConnectionClosed | tungstenite::Error::AlreadyClosed) => {
                    return Err("closed the connection".into());
                }
                Err(e) => return Err(e.to_string()),
            };
            match message {
                Message::Text(text) => self.on_request(k, text.as_str()),
                Message::Close(_) => return Err("closed the connection".into()),
                _ => {} // binary (client publishing) is not offered; pings are answered
            }
        }
    }

    fn on_request(&mut self, k: usize, text: &str) {
        let Ok(v) = serde_json::from_str::<Value>(text) else {
            self.status(k, 2, "not a JSON message");
            return;
        };
        match v["op"].as_str() {
            Some("subscribe") => {
                for s in v["subscriptions"].as_array().into_iter().flatten() {
                    let (Some(id), Some(channel)) = (s["id"].as_u64(), s["channelId"].as_u64())
                    else {
                        continue;
                    };
                    let (id, channel) = (id as u32, channel as u32);
                    if !self.channels.iter().any(|c| c.id == channel) {
                        self.status(k, 1, &format!("no channel {channel}"));
                        continue;
                    }
                    if self.clients[k].subscriptions.values().any(|&s| s == id) {
                        self.status(k, 2, &format!("subscription id {id} is already in use"));
                        continue;
                    }
                    self.clients[k].subscriptions.insert(channel, id);
                    self.clients[k].fresh.push(channel);
                }
            }
            Some("unsubscribe") => {
                let ids: Vec<u32> = v["subscriptionIds"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .filter_map(|x| x.as_u64().map(|x| x as u32))
                    .collect();
                self.clients[k]
                    .subscriptions
                    .retain(|_, s| !ids.contains(s));
            }
            Some(op) => self.status(
                k,
                1,
                &format!(
                    "`{op}` is not served: this server streams its channels and takes no input"
                ),
            ),
            None => self.status(k, 2, "a message without `op`"),
        }
    }

    fn status(&mut self, k: usize, level: u8, message: &str) {
        let m = json!({"op": "status", "level": level, "message": message});
        let _ = self.clients[k].socket.send(Message::text(m.to_string()));
    }

    /// Sends `payload` of channel `id` to the clients that subscribed to it since the last
    /// call (what a channel sent once, such as the URDF, reaches a client that comes later).
    pub fn welcome(&mut self, id: u32, payload: &[u8]) {
        for c in &mut self.clients {
            if c.fresh.contains(&id)
                && let Some(&sub) = c.subscriptions.get(&id)
            {
                let frame = message_data(sub, 0, payload);
                if c.socket.send(Message::binary(frame)).is_ok() {
                    self.sent += 1;
                }
            }
            c.fresh.clear();
        }
    }

    /// Sends `payload` of channel `id`, received at `log_time_ns`, to every client that
    /// subscribes to it.
    pub fn publish(&mut self, id: u32, log_time_ns: u64, payload: &[u8]) {
        for c in &mut self.clients {
            let Some(&sub) = c.subscriptions.get(&id) else {
                continue;
            };
            let frame = message_data(sub, log_time_ns, payload);
            match c.socket.send(Message::binary(frame)) {
                Ok(()) => self.sent += 1,
                Err(tungstenite::Error::Io(e)) if e.kind() == ErrorKind::WouldBlock => {
                    self.sent += 1; // buffered, sent with the next flush
                }
                Err(tungstenite::Error::WriteBufferFull(_)) => self.dropped += 1,
                Err(_) => self.dropped += 1, // it left: the next poll says so
            }
        }
    }
}

/// A Message Data frame: opcode 1, subscription id, receive time [ns] (little-endian), payload.
fn message_data(subscription: u32, log_time_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut frame = Vec::with_capacity(13 + payload.len());
    frame.push(1u8);
    frame.extend_from_slice(&subscription.to_le_bytes());
    frame.extend_from_slice(&log_time_ns.to_le_bytes());
    frame.extend_from_slice(payload);
    frame
}
