//! A scripted HTTP server on `127.0.0.1` that plays an LLM or VLM endpoint in tests: each connection's
//! request gets the next scripted [`Reply`] (well-formed JSON, an error status, a slow answer, or no
//! answer at all), and every request is kept ([`Received`]) for the test to inspect. vigil's own tests
//! use it for the HTTP backends and the VLM monitor; it is public so that a monitor built on vigil can
//! be tested the same way without a network.
//!
//! ```
//! use vigil_models::testing::{Reply, TestServer};
//!
//! let server = TestServer::start(vec![Reply::status(429, "slow down"), Reply::json(&serde_json::json!({"ok": true}))]);
//! assert!(server.base_url.starts_with("http://127.0.0.1:"));
//! assert!(server.requests().is_empty());
//! ```

use std::fmt::Write as _;
use std::io::{BufRead as _, BufReader, Read as _, Write as _};
use std::net::{TcpListener, TcpStream};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

/// One scripted answer of the test server.
#[derive(Debug, Clone)]
pub enum Reply {
    /// Status, extra headers, body.
    Respond(u16, Vec<(String, String)>, String),
    /// Read the request, then never answer (until the client gives up).
    Hang,
    /// Wait, then send the reply (a slow server).
    Delay(Duration, Box<Reply>),
}

impl Reply {
    /// 200 with a JSON body.
    pub fn json(body: &serde_json::Value) -> Self {
        Self::Respond(
            200,
            vec![("Content-Type".into(), "application/json".into())],
            body.to_string(),
        )
    }
    /// A status with a plain body.
    pub fn status(code: u16, body: &str) -> Self {
        Self::Respond(code, vec![], body.to_string())
    }
    /// This reply after `delay`.
    #[must_use]
    pub fn after(self, delay: Duration) -> Self {
        Self::Delay(delay, Box::new(self))
    }
}

/// A request the server received.
#[derive(Debug, Clone)]
pub struct Received {
    /// Request line, e.g. `POST /v1/completions HTTP/1.1`.
    pub line: String,
    /// Lower-cased header names with their values.
    pub headers: Vec<(String, String)>,
    /// The body parsed as JSON (Null if it is not JSON).
    pub body: serde_json::Value,
}

/// A server on 127.0.0.1:0 answering each connection's request with the next scripted reply (the last
/// reply repeats). One request per connection (`Connection: close`).
pub struct TestServer {
    /// `http://127.0.0.1:PORT/v1`.
    pub base_url: String,
    /// Requests received so far.
    pub received: Arc<Mutex<Vec<Received>>>,
}

fn answer(mut stream: TcpStream, reply: Reply) {
    match reply {
        Reply::Hang => {
            // Hold the connection open without answering; the client times out.
            std::thread::sleep(Duration::from_secs(30));
            drop(stream);
        }
        Reply::Delay(delay, reply) => {
            std::thread::sleep(delay);
            answer(stream, *reply);
        }
        Reply::Respond(code, headers, body) => {
            let mut head = format!(
                "HTTP/1.1 {code} Scripted\r\nContent-Length: {}\r\nConnection: close\r\n",
                body.len()
            );
            for (k, v) in headers {
                let _ = write!(head, "{k}: {v}\r\n");
            }
            head.push_str("\r\n");
            let _ = stream.write_all(head.as_bytes());
            let _ = stream.write_all(body.as_bytes());
            let _ = stream.flush();
        }
    }
}

fn read_request(stream: &mut TcpStream) -> Option<Received> {
    let mut reader = BufReader::new(stream.try_clone().ok()?);
    let mut line = String::new();
    reader.read_line(&mut line).ok()?;
    let mut headers = Vec::new();
    let mut len = 0usize;
    loop {
        let mut h = String::new();
        reader.read_line(&mut h).ok()?;
        let h = h.trim_end();
        if h.is_empty() {
            break;
        }
        if let Some((k, v)) = h.split_once(':') {
            let (k, v) = (k.trim().to_ascii_lowercase(), v.trim().to_string());
            if k == "content-length" {
                len = v.parse().unwrap_or(0);
            }
            headers.push((k, v));
        }
    }
    let mut body = vec![0u8; len];
    reader.read_exact(&mut body).ok()?;
    Some(Received {
        line: line.trim_end().to_string(),
        headers,
        body: serde_json::from_slice(&body).unwrap_or(serde_json::Value::Null),
    })
}

impl TestServer {
    /// Starts the server in a thread with its script (an empty script answers 500).
    ///
    /// # Panics
    /// When no local port can be bound (it is a test helper).
    pub fn start(script: Vec<Reply>) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").expect("binding a test port");
        let port = listener
            .local_addr()
            .expect("a bound listener has an address")
            .port();
        let script = if script.is_empty() {
            vec![Reply::status(500, "empty script")]
        } else {
            script
        };
        let received = Arc::new(Mutex::new(Vec::new()));
        let log = Arc::clone(&received);
        std::thread::spawn(move || {
            let mut i = 0usize;
            for stream in listener.incoming() {
                let Ok(mut stream) = stream else { continue };
                let Some(req) = read_request(&mut stream) else {
                    continue;
                };
                log.lock().unwrap_or_else(PoisonError::into_inner).push(req);
                let reply = script[i.min(script.len() - 1)].clone();
                i += 1;
                // Each answer in its own thread, so that a slow or hanging one does not hold up the next.
                std::thread::spawn(move || answer(stream, reply));
            }
        });
        Self {
            base_url: format!("http://127.0.0.1:{port}/v1"),
            received,
        }
    }

    /// Requests received so far.
    pub fn requests(&self) -> Vec<Received> {
        self.received
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }
}
