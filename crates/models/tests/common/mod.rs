//! Test helpers: the local model loaded once per test binary, and a scripted HTTP server.

#![allow(dead_code)]

use std::fmt::Write as _;
use std::io::{BufRead as _, BufReader, Read as _, Write as _};
use std::net::{TcpListener, TcpStream};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use vigil_models::LocalModel;

/// The embedded default model, fetched through vigil's own fetch path (never skipped) and loaded once.
pub fn model() -> &'static LocalModel {
    static MODEL: OnceLock<LocalModel> = OnceLock::new();
    MODEL
        .get_or_init(|| LocalModel::load_default().expect("fetching and loading the default model"))
}

/// One scripted answer of the test server.
#[derive(Debug, Clone)]
pub enum Reply {
    /// Status, extra headers, body.
    Respond(u16, Vec<(String, String)>, String),
    /// Read the request, then never answer (until the client gives up).
    Hang,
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
    /// Starts the server in a thread with its script.
    pub fn start(script: Vec<Reply>) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").expect("binding a test port");
        let port = listener.local_addr().unwrap().port();
        let received = Arc::new(Mutex::new(Vec::new()));
        let log = Arc::clone(&received);
        std::thread::spawn(move || {
            let mut i = 0usize;
            for stream in listener.incoming() {
                let Ok(mut stream) = stream else { continue };
                let Some(req) = read_request(&mut stream) else {
                    continue;
                };
                log.lock().unwrap().push(req);
                let reply = script[i.min(script.len() - 1)].clone();
                i += 1;
                match reply {
                    Reply::Hang => {
                        // Hold the connection open without answering; the client times out.
                        std::thread::spawn(move || {
                            std::thread::sleep(Duration::from_secs(30));
                            drop(stream);
                        });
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
        });
        Self {
            base_url: format!("http://127.0.0.1:{port}/v1"),
            received,
        }
    }

    /// Requests received so far.
    pub fn requests(&self) -> Vec<Received> {
        self.received.lock().unwrap().clone()
    }
}
