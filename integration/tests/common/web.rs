//! The gateway's HTTP API and live WebSocket from the tests: HTTP/1.1 and an RFC 6455 client
//! written by hand over `TcpStream` (what the browser does, without a browser).

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use serde_json::{Value, json};

/// One HTTP/1.1 request; returns (status, headers, body).
pub fn http(host: &str, port: u16, request: &str) -> (u16, String, String) {
    let mut s = TcpStream::connect((host, port)).expect("connect");
    s.write_all(request.as_bytes()).expect("write");
    let mut reply = String::new();
    s.read_to_string(&mut reply).expect("read");
    let (head, body) = reply.split_once("\r\n\r\n").unwrap_or((&reply, ""));
    let status = head.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    (status, head.to_owned(), body.to_owned())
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
