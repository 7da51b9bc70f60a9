//! A scripted HTTP server on `127.0.0.1` that plays an LLM or VLM endpoint in tests: each connection's
//! request gets the next scripted [`Reply`] (well-formed JSON, an error status, a slow answer, or no
//! answer at all), and every request is kept ([`Received`]) for the test to inspect. vigil's own tests
//! use it for the HTTP backends and the VLM monitor; it is public so that a monitor built on vigil can
//! be tested the same way without a network. [`TestServer::serve`] answers each request from a
//! function of it instead of a script.
//!
//! [`ToyModel`] is a deterministic toy [`LanguageModel`](crate::LanguageModel) over whitespace-and-
//! punctuation tokens, and [`completions_server`] serves it as an OpenAI-compatible `/completions`
//! endpoint, optionally with the faults of real servers (a list of prompts refused with HTTP 500,
//! echoed log-probabilities shifted by one token), to test [`check`](crate::check) and the HTTP
//! backends end to end.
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

/// Answers a request (for [`TestServer::serve`]).
pub type Handler = Arc<dyn Fn(&Received) -> Reply + Send + Sync>;

/// A server on 127.0.0.1:0 answering each connection's request with the next scripted reply (the last
/// reply repeats), or with what a [`Handler`] makes of it. One request per connection
/// (`Connection: close`).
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
        let script = if script.is_empty() {
            vec![Reply::status(500, "empty script")]
        } else {
            script
        };
        let next = std::sync::atomic::AtomicUsize::new(0);
        Self::serve(Arc::new(move |_: &Received| {
            let i = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            script[i.min(script.len() - 1)].clone()
        }))
    }

    /// Starts the server in a thread answering each request with `handler(&request)`.
    ///
    /// # Panics
    /// When no local port can be bound (it is a test helper).
    pub fn serve(handler: Handler) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").expect("binding a test port");
        let port = listener
            .local_addr()
            .expect("a bound listener has an address")
            .port();
        let received = Arc::new(Mutex::new(Vec::new()));
        let log = Arc::clone(&received);
        std::thread::spawn(move || {
            for stream in listener.incoming() {
                let Ok(mut stream) = stream else { continue };
                let Some(req) = read_request(&mut stream) else {
                    continue;
                };
                let reply = handler(&req);
                log.lock().unwrap_or_else(PoisonError::into_inner).push(req);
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

/// A deterministic toy language model for tests: tokens are words with their leading space, numbers
/// and single punctuation characters (`"Count: 1, 2,"` is `["Count", ":", " 1", ",", " 2", ","]`),
/// and the next-token distribution follows a few fixed rules: a number is followed by `","`, a
/// `","` after a number `n` by `" n+1"`, a weekday list by the next weekday, `"is"` by `" Paris"`,
/// `" Paris"` by `"."`, `"."` by `"\n"`, `"\n"` by `"The"`, `"Count:"` by `" 1"`, `"Answer:"` by
/// `" yes"`, anything else by `" the"`. That token has probability 0.6, `"\n"` 0.1, each of a
/// fixed set of common tokens ([`ToyModel::COMMON`]) 0.2 / their number, any other token 1e-4.
///
/// [`ToyModel::with_shifted_logprobs`] makes it report each token's log-probability under the
/// distribution that predicts the *next* token (the off-by-one of llama-cpp-python 0.3's echoed
/// prompt log-probabilities); generation stays right.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ToyModel {
    shifted: bool,
}

const WEEKDAYS: [&str; 7] = [
    "Monday",
    "Tuesday",
    "Wednesday",
    "Thursday",
    "Friday",
    "Saturday",
    "Sunday",
];

impl ToyModel {
    /// Tokens that get 0.2 / their number of probability each when they are not the predicted one.
    pub const COMMON: [&'static str; 22] = [
        " 0", " 1", " 2", " 3", " 4", " 5", " 6", " 7", " 8", " 9", ",", ".", " the", " and",
        " of", " yes", " no", " Paris", " is", " a", "The", ":",
    ];

    /// The toy model, reporting log-probabilities correctly.
    pub fn new() -> Self {
        Self::default()
    }

    /// The same model reporting log-probabilities shifted by one token when `shifted`.
    #[must_use]
    pub fn with_shifted_logprobs(mut self, shifted: bool) -> Self {
        self.shifted = shifted;
        self
    }

    /// Splits text into the toy's tokens.
    pub fn tokenize(text: &str) -> Vec<String> {
        let chars: Vec<char> = text.chars().collect();
        let mut tokens = Vec::new();
        let mut i = 0;
        while i < chars.len() {
            let start = i;
            if chars[i] == ' ' && chars.get(i + 1).is_some_and(|c| !c.is_whitespace()) {
                i += 1;
            }
            if chars[i].is_alphanumeric() {
                while i < chars.len() && chars[i].is_alphanumeric() {
                    i += 1;
                }
            } else {
                i += 1;
            }
            tokens.push(chars[start..i].iter().collect());
        }
        tokens
    }

    /// The most likely token after `context` (tokens).
    pub fn next_token(context: &[String]) -> String {
        let word = |t: &String| t.strip_prefix(' ').unwrap_or(t).to_string();
        let last = context.last().map(word);
        let prev = context.len().checked_sub(2).map(|i| word(&context[i]));
        let weekday = |w: &str| WEEKDAYS.iter().position(|d| *d == w);
        let Some(last) = last else {
            return "The".to_string();
        };
        if last == "," {
            if let Some(n) = prev.as_deref().and_then(|p| p.parse::<u64>().ok()) {
                return format!(" {}", n + 1);
            }
            if let Some(d) = prev.as_deref().and_then(weekday) {
                return format!(" {}", WEEKDAYS[(d + 1) % 7]);
            }
            return " and".to_string();
        }
        if last.parse::<u64>().is_ok() || weekday(&last).is_some() {
            return ",".to_string();
        }
        match (last.as_str(), prev.as_deref()) {
            (":", Some("Count")) => " 1",
            (":", Some("Answer")) => " yes",
            ("is", _) => " Paris",
            ("Paris", _) => ".",
            (".", _) => "\n",
            ("\n", _) => "The",
            ("the", _) => " end",
            _ => " the",
        }
        .to_string()
    }

    /// The true log-probability of `token` after `context`.
    pub fn logprob(context: &[String], token: &str) -> f64 {
        if token == Self::next_token(context) {
            0.6f64.ln()
        } else if token == "\n" {
            0.1f64.ln()
        } else if Self::COMMON.contains(&token) {
            (0.2 / Self::COMMON.len() as f64).ln()
        } else {
            1e-4f64.ln()
        }
    }

    /// The log-probability reported for the token at `i` of `tokens`: given the tokens before it, or
    /// (shifted) given the tokens up to and including it. `None` for the first token when not shifted.
    fn reported(self, tokens: &[String], i: usize) -> Option<f64> {
        if self.shifted {
            Some(Self::logprob(&tokens[..=i], &tokens[i]))
        } else {
            (i > 0).then(|| Self::logprob(&tokens[..i], &tokens[i]))
        }
    }

    /// Greedy tokens after `prompt`, cut before the first stop string.
    fn greedy(prompt: &str, stop: &[String], max_tokens: usize) -> (String, usize, bool) {
        let mut tokens = Self::tokenize(prompt);
        let mut text = String::new();
        for n in 0..max_tokens {
            let next = Self::next_token(&tokens);
            text.push_str(&next);
            tokens.push(next);
            let (cut, stopped) = crate::lm::cut_at_stop(&text, stop);
            if stopped {
                return (cut.to_string(), n + 1, true);
            }
        }
        (text, max_tokens, false)
    }

    /// The `/completions` answer to one echoed prompt: tokens, reported log-probabilities and text
    /// offsets of the prompt, then one generated token.
    fn echo_choice(self, index: usize, text: &str) -> serde_json::Value {
        let mut tokens = Self::tokenize(text);
        let mut logprobs: Vec<Option<f64>> = (0..tokens.len())
            .map(|i| self.reported(&tokens, i))
            .collect();
        let next = Self::next_token(&tokens);
        logprobs.push(Some(Self::logprob(&tokens, &next)));
        tokens.push(next);
        let offsets: Vec<usize> = tokens
            .iter()
            .scan(0, |at, t| {
                let start = *at;
                *at += t.chars().count();
                Some(start)
            })
            .collect();
        serde_json::json!({
            "index": index,
            "text": tokens.concat(),
            "logprobs": { "tokens": tokens, "token_logprobs": logprobs, "text_offset": offsets },
            "finish_reason": "length",
        })
    }
}

impl crate::LanguageModel for ToyModel {
    fn name(&self) -> String {
        if self.shifted {
            "toy-shifted".to_string()
        } else {
            "toy".to_string()
        }
    }

    /// Greedy at every temperature.
    fn generate(
        &self,
        prompt: &str,
        stop: &[String],
        max_tokens: usize,
        _temperature: f64,
    ) -> crate::Result<crate::Generation> {
        let (text, tokens, stopped) = Self::greedy(prompt, stop, max_tokens);
        Ok(crate::Generation {
            text,
            tokens: Some(tokens),
            finish_reason: if stopped {
                crate::FinishReason::Stop
            } else {
                crate::FinishReason::Length
            },
        })
    }

    fn score_detailed(
        &self,
        prompt: &str,
        continuations: &[String],
    ) -> crate::Result<Vec<crate::ContinuationScore>> {
        if prompt.is_empty() {
            return Err(crate::ModelError::EmptyPrompt);
        }
        let prompt_tokens = Self::tokenize(prompt);
        Ok(continuations
            .iter()
            .map(|c| {
                let mut all = prompt_tokens.clone();
                all.extend(Self::tokenize(c));
                let token_logprobs: Vec<f64> = (prompt_tokens.len()..all.len())
                    .map(|i| self.reported(&all, i).unwrap_or_default())
                    .collect();
                crate::ContinuationScore {
                    logprob: token_logprobs.iter().sum(),
                    tokens: all[prompt_tokens.len()..].to_vec(),
                    token_logprobs,
                }
            })
            .collect())
    }
}

/// A JSON string as a list of one, a list's strings, or `None` for anything else (the shapes of
/// the API's `prompt` and `stop`).
fn string_or_list(v: &serde_json::Value) -> Option<Vec<String>> {
    match v {
        serde_json::Value::String(s) => Some(vec![s.clone()]),
        serde_json::Value::Array(items) => Some(
            items
                .iter()
                .filter_map(|s| s.as_str().map(str::to_string))
                .collect(),
        ),
        _ => None,
    }
}

/// Serves `model` as an OpenAI-compatible `/completions` endpoint: requests with `echo: true` get the
/// prompt's tokens with their log-probabilities (as the model reports them, so shifted for a
/// [`ToyModel::with_shifted_logprobs`] model) and one generated token; other requests get up to
/// `max_tokens` greedy tokens, cut at `stop`. With `refuse_lists`, a `prompt` that is a list of more
/// than one string is answered with HTTP 500, as llama-cpp-python's server does. Other paths get 404.
pub fn completions_server(model: ToyModel, refuse_lists: bool) -> TestServer {
    TestServer::serve(Arc::new(move |req: &Received| {
        if !req.line.contains("/completions ") {
            return Reply::status(404, "not found");
        }
        let body = &req.body;
        let Some(prompts) = string_or_list(&body["prompt"]) else {
            return Reply::status(422, "`prompt` must be a string or a list of strings");
        };
        if refuse_lists && prompts.len() > 1 {
            return Reply::status(500, "Internal Server Error: assert len(prompt) <= 1");
        }
        if body["echo"] == serde_json::Value::Bool(true) {
            let choices: Vec<_> = prompts
                .iter()
                .enumerate()
                .map(|(i, p)| model.echo_choice(i, p))
                .collect();
            return Reply::json(&serde_json::json!({ "choices": choices }));
        }
        let stop = string_or_list(&body["stop"]).unwrap_or_default();
        let max_tokens = body["max_tokens"].as_u64().unwrap_or(16) as usize;
        let choices: Vec<_> = prompts
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let (text, _, stopped) = ToyModel::greedy(p, &stop, max_tokens);
                serde_json::json!({
                    "index": i,
                    "text": text,
                    "finish_reason": if stopped { "stop" } else { "length" },
                })
            })
            .collect();
        Reply::json(&serde_json::json!({ "choices": choices }))
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::LanguageModel as _;

    #[test]
    fn toy_tokens_and_greedy_text() {
        assert_eq!(
            ToyModel::tokenize("Count: 1, 2,\nA"),
            vec!["Count", ":", " 1", ",", " 2", ",", "\n", "A"]
        );
        let g = ToyModel::new()
            .generate("Count: 1, 2, 3,", &[], 4, 0.0)
            .unwrap();
        assert_eq!(g.text, " 4, 5,");
        let g = ToyModel::new()
            .generate("The capital of France is", &[".".to_string()], 8, 0.0)
            .unwrap();
        assert_eq!(
            (g.text.as_str(), g.finish_reason),
            (" Paris", crate::FinishReason::Stop)
        );
    }

    #[test]
    fn toy_scores_and_their_shifted_report() {
        let s = ToyModel::new()
            .score("Count: 1, 2, 3,", &[" 4".into()])
            .unwrap();
        assert!((s[0] - 0.6f64.ln()).abs() < 1e-12);
        // Shifted: " 4" under the distribution after " 4", which predicts ",".
        let s = ToyModel::new()
            .with_shifted_logprobs(true)
            .score("Count: 1, 2, 3,", &[" 4".into()])
            .unwrap();
        assert!((s[0] - (0.2 / 22.0f64).ln()).abs() < 1e-12);
    }
}
