//! The gateway's HTTP API and live WebSocket from the tests: HTTP/1.1 and an RFC 6455 client
//! written by hand over `TcpStream` (what the browser does, without a browser).

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use serde_json::{Value, json};

/// One HTTP/1.1 request; returns (status, headers, body).
pub fn http(host: &str, port: u16, request: &str) -> (u16, String, String) {
    let (status, head, body) = http_bytes(host, port, request);
    (status, head, String::from_utf8_lossy(&body).into_owned())
}

/// One HTTP/1.1 request; returns (status, headers, body bytes), a chunked body decoded.
pub fn http_bytes(host: &str, port: u16, request: &str) -> (u16, String, Vec<u8>) {
    let mut s = TcpStream::connect((host, port)).expect("connect");
    s.write_all(request.as_bytes()).expect("write");
    let mut reply = Vec::new();
    s.read_to_end(&mut reply).expect("read");
    let split = reply.windows(4).position(|w| w == b"\r\n\r\n").unwrap_or(reply.len());
    let head = String::from_utf8_lossy(&reply[..split]).into_owned();
    let body = reply.get(split + 4..).unwrap_or_default();
    let status = head.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    let chunked = head.lines().any(|l| l.eq_ignore_ascii_case("transfer-encoding: chunked"));
    (status, head, if chunked { dechunk(body) } else { body.to_vec() })
}

/// A `Transfer-Encoding: chunked` body's bytes (RFC 9112 §7.1; no trailers expected).
fn dechunk(mut body: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    while let Some(eol) = body.windows(2).position(|w| w == b"\r\n") {
        let size = String::from_utf8_lossy(&body[..eol]);
        let size = usize::from_str_radix(size.split(';').next().unwrap_or_default().trim(), 16).expect("chunk size");
        if size == 0 {
            break;
        }
        out.extend_from_slice(&body[eol + 2..eol + 2 + size]);
        body = &body[eol + 2 + size + 2..];
    }
    out
}

/// A dashboard session: the cookie (`name=value`) and its CSRF token.
pub struct Session {
    pub cookie: String,
    pub csrf: String,
}

/// Logs in at the gateway on `host:port`.
pub fn login(host: &str, port: u16, user: &str, password: &str) -> Session {
    let body = json!({ "username": user, "password": password }).to_string();
    let (status, head, reply) = http(
        host,
        port,
        &format!(
            "POST /api/login HTTP/1.1\r\nHost: {host}:{port}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        ),
    );
    assert_eq!(status, 200, "{head}\n{reply}");
    let cookie = head.lines().find_map(|l| l.strip_prefix("set-cookie: ")).expect("cookie");
    let cookie = cookie.split(';').next().expect("name=value").to_owned();
    let body: Value = serde_json::from_str(&reply).expect("session JSON");
    Session { cookie, csrf: body["csrf"].as_str().expect("csrf").to_owned() }
}

/// A request with the session's cookie (and CSRF token); returns (status, body as JSON or null).
pub fn api(host: &str, port: u16, s: &Session, method: &str, path: &str, body: Option<&Value>) -> (u16, Value) {
    let body = body.map(Value::to_string).unwrap_or_default();
    let (status, _, reply) = http(
        host,
        port,
        &format!(
            "{method} {path} HTTP/1.1\r\nHost: {host}:{port}\r\nCookie: {}\r\nX-CSRF-Token: {}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
            s.cookie,
            s.csrf,
            body.len()
        ),
    );
    (status, serde_json::from_str(&reply).unwrap_or(Value::Null))
}

/// The client side of a WebSocket: masked text frames out, frames in.
pub struct Ws {
    reader: BufReader<TcpStream>,
    writer: TcpStream,
}

pub enum Frame {
    Text(Value),
    Binary(Vec<u8>),
}

impl Ws {
    pub fn open(host: &str, port: u16, cookie: &str, origin: &str) -> Result<Ws, String> {
        let mut s = TcpStream::connect((host, port)).map_err(|e| e.to_string())?;
        s.set_read_timeout(Some(Duration::from_secs(10))).map_err(|e| e.to_string())?;
        write!(
            s,
            "GET /api/live HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
             Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\nOrigin: {origin}\r\nCookie: {cookie}\r\n\r\n"
        )
        .map_err(|e| e.to_string())?;
        let mut reader = BufReader::new(s.try_clone().map_err(|e| e.to_string())?);
        let mut status = String::new();
        reader.read_line(&mut status).map_err(|e| e.to_string())?;
        let mut head = status.clone();
        loop {
            let mut line = String::new();
            reader.read_line(&mut line).map_err(|e| e.to_string())?;
            head.push_str(&line);
            if line == "\r\n" || line.is_empty() {
                break;
            }
        }
        if !status.contains(" 101 ") {
            return Err(head);
        }
        Ok(Ws { reader, writer: s })
    }

    pub fn send(&mut self, text: &str) {
        let mask = [0x37, 0xfa, 0x21, 0x3d];
        let payload = text.as_bytes();
        let mut frame = vec![0x81];
        match payload.len() {
            n if n < 126 => frame.push(0x80 | n as u8),
            n => {
                frame.push(0x80 | 126);
                frame.extend_from_slice(&(n as u16).to_be_bytes());
            }
        }
        frame.extend_from_slice(&mask);
        frame.extend(payload.iter().enumerate().map(|(i, b)| b ^ mask[i % 4]));
        self.writer.write_all(&frame).expect("ws send");
    }

    pub fn recv(&mut self) -> Frame {
        loop {
            let mut h = [0u8; 2];
            self.reader.read_exact(&mut h).expect("ws frame header");
            let len = match h[1] & 0x7f {
                126 => {
                    let mut b = [0u8; 2];
                    self.reader.read_exact(&mut b).expect("len16");
                    u64::from(u16::from_be_bytes(b))
                }
                127 => {
                    let mut b = [0u8; 8];
                    self.reader.read_exact(&mut b).expect("len64");
                    u64::from_be_bytes(b)
                }
                n => u64::from(n),
            };
            let mut payload = vec![0u8; len as usize];
            self.reader.read_exact(&mut payload).expect("ws payload");
            match h[0] & 0x0f {
                1 => return Frame::Text(serde_json::from_slice(&payload).expect("JSON text frame")),
                2 => return Frame::Binary(payload),
                8 => panic!("the gateway closed the stream: {}", String::from_utf8_lossy(&payload)),
                _ => {}
            }
        }
    }

    /// The next `robot/state` on the stream that shows the robot holding with a `watchdog`
    /// fault (what a cut link looks like on the dashboard), within `timeout`.
    pub fn watchdog_hold(&mut self, timeout: Duration) -> Value {
        self.text_until(timeout, "the hold on the dashboard's stream", |v| {
            v["topic"] == "robot/state"
                && v["data"]["mode"] == "hold"
                && v["data"]["faults"].as_array().is_some_and(|f| f.iter().any(|f| f["code"] == "watchdog"))
        })
    }

    /// The next text frame `pick` accepts, within `timeout`.
    pub fn text_until(&mut self, timeout: Duration, what: &str, pick: impl Fn(&Value) -> bool) -> Value {
        let deadline = Instant::now() + timeout;
        loop {
            assert!(Instant::now() < deadline, "no {what} within {timeout:?}");
            if let Frame::Text(v) = self.recv()
                && pick(&v)
            {
                return v;
            }
        }
    }
}

/// A logged-in dashboard at `host:port`, driven as the browser drives it.
pub struct Dashboard {
    pub host: String,
    pub port: u16,
    pub session: Session,
}

impl Dashboard {
    pub fn login(host: &str, port: u16, user: &str, password: &str) -> Dashboard {
        Dashboard { host: host.to_owned(), port, session: login(host, port, user, password) }
    }

    pub fn api(&self, method: &str, path: &str, body: Option<&Value>) -> (u16, Value) {
        api(&self.host, self.port, &self.session, method, path, body)
    }

    /// A GET with the session's cookie; returns (status, body bytes).
    pub fn get_bytes(&self, path: &str) -> (u16, Vec<u8>) {
        let (host, port) = (&self.host, self.port);
        let request = format!(
            "GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\nCookie: {}\r\nConnection: close\r\n\r\n",
            self.session.cookie
        );
        let (status, _, body) = http_bytes(host, port, &request);
        (status, body)
    }

    pub fn health(&self) -> Value {
        let (status, h) = self.api("GET", "/api/health", None);
        assert_eq!(status, 200, "{h}");
        h
    }

    /// Whether the gateway's health shows all seven services alive.
    pub fn all_alive(&self) -> bool {
        all_alive(&self.health())
    }

    /// Starts an exam through the API (as the dashboard does), retrying while the planner is not
    /// reachable yet or has no robot state yet; returns its id.
    pub fn start_exam(&self, pseudonym: &str) -> String {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let body = json!({ "patient_pseudonym": pseudonym });
            let (status, reply) = self.api("POST", "/api/exams", Some(&body));
            match status {
                202 => return reply["exam_id"].as_str().expect("exam_id").to_owned(),
                503 | 409 if !reply["error"].as_str().unwrap_or_default().contains("already running") => {}
                _ => panic!("exam refused: {status} {reply}"),
            }
            assert!(Instant::now() < deadline, "exam not started: {status} {reply}");
            std::thread::sleep(Duration::from_millis(250));
        }
    }

    /// The exam's report from the history, once it has one; `log()` (the planner's log) in the
    /// failure when it has none in time.
    pub fn wait_report(&self, id: &str, timeout: Duration, log: &dyn Fn() -> String) -> Value {
        let deadline = Instant::now() + timeout;
        loop {
            let (status, r) = self.api("GET", &format!("/api/exams/{id}"), None);
            if status == 200 {
                return r;
            }
            assert!(
                Instant::now() < deadline,
                "no report of {id} within {timeout:?}: {status} {r}\n--- planner log\n{}",
                log()
            );
            std::thread::sleep(Duration::from_millis(250));
        }
    }
}

/// Whether a `/api/health` reply shows all seven services alive.
pub fn all_alive(health: &Value) -> bool {
    ["robot", "perception", "planner", "mpc", "tracker", "gateway", "recorder"]
        .iter()
        .all(|s| health["services"][*s] == true)
}

/// The exam was measured; if not, its report and `log` (the planner's) say why.
pub fn assert_measured(report: &Value, log: &str) {
    assert_eq!(report["outcome"], "measured", "{report}\n--- planner log\n{log}");
}
