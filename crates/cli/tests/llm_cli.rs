//! End-to-end tests of `vigil llm generate|score|check`: the local model (fetched through vigil's own
//! fetch path) and the OpenAI-compatible backend against a one-shot local HTTP server and against the
//! toy completions server of `vigil_models::testing` (one prompt per request, correct or shifted
//! log-probabilities).

mod common;

use std::io::{BufRead as _, BufReader, Read as _, Write as _};
use std::net::TcpListener;

use common::{stderr, stdout, vigil};
use vigil_models::testing::{ToyModel, completions_server};

/// Serves `body` (200, JSON) to the first request and returns the base URL and the request body.
fn one_shot_server(body: String) -> (String, std::thread::JoinHandle<serde_json::Value>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}/v1", listener.local_addr().unwrap());
    let handle = std::thread::spawn(move || {
        let (mut stream, _) = listener.accept().unwrap();
        let mut reader = BufReader::new(stream.try_clone().unwrap());
        let mut len = 0;
        loop {
            let mut line = String::new();
            reader.read_line(&mut line).unwrap();
            if line.trim().is_empty() {
                break;
            }
            if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
                len = v.trim().parse().unwrap();
            }
        }
        let mut req = vec![0; len];
        reader.read_exact(&mut req).unwrap();
        write!(
            stream,
            "HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        )
        .unwrap();
        serde_json::from_slice(&req).unwrap()
    });
    (url, handle)
}

#[test]
fn llm_score_local_prints_json_scores() {
    let o = vigil(&[
        "llm",
        "score",
        "--prompt",
        "The capital of France is",
        "--candidate",
        " Paris",
        "--candidate",
        " a banana",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let scores = v["scores"].as_array().unwrap();
    assert_eq!(scores.len(), 2);
    assert_eq!(scores[0]["candidate"], " Paris");
    assert_eq!(scores[1]["tokens"], serde_json::json!([" a", " banana"]));
    let lp = |i: usize| scores[i]["logprob"].as_f64().unwrap();
    assert!(lp(0) > lp(1) && lp(0) < 0.0, "{v}");
}

#[test]
fn llm_generate_local_answers_with_the_chat_template() {
    let o = vigil(&[
        "llm",
        "generate",
        "--prompt",
        "What is the capital of France?",
        "--chat",
        "--max-tokens",
        "12",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert!(v["text"].as_str().unwrap().contains("Paris"), "{v}");
    assert!(v["model"].as_str().unwrap().starts_with("local:"));
}

#[test]
fn llm_score_openai_backend_uses_echo_logprobs() {
    let answer = serde_json::json!({ "choices": [{
        "index": 0, "text": "Say yes\n",
        "logprobs": { "tokens": ["Say", " yes", "\n"], "token_logprobs": [null, -0.5, -2.0],
                      "text_offset": [0, 3, 7] },
    }]});
    let (url, server) = one_shot_server(answer.to_string());
    let o = vigil(&[
        "llm",
        "score",
        "--backend",
        "openai",
        "--base-url",
        &url,
        "--model",
        "m",
        "--prompt",
        "Say",
        "--candidate",
        " yes",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["scores"][0]["logprob"], -0.5);
    let req = server.join().unwrap();
    assert_eq!(req["echo"], true);
    assert_eq!(req["prompt"], serde_json::json!(["Say yes"]));
}

#[test]
fn llm_score_chat_backend_refuses_with_a_clear_error() {
    let o = vigil(&[
        "llm",
        "score",
        "--backend",
        "openai-chat",
        "--base-url",
        "http://127.0.0.1:9/v1",
        "--prompt",
        "p",
        "--candidate",
        "a",
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("cannot score"), "{}", stderr(&o));
}

#[test]
fn llm_score_falls_back_to_one_prompt_per_request() {
    let server = completions_server(ToyModel::new(), true);
    let o = vigil(&[
        "llm",
        "score",
        "--backend",
        "openai",
        "--base-url",
        &server.base_url,
        "--model",
        "toy",
        "--prompt",
        "Count: 1, 2, 3,",
        "--candidate",
        " 4",
        "--candidate",
        " 5",
        "--candidate",
        " the end",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let lp = |i: usize| v["scores"][i]["logprob"].as_f64().unwrap();
    assert!((lp(0) - 0.6f64.ln()).abs() < 1e-9, "{v}");
    assert!(lp(0) > lp(1) && lp(1) > lp(2), "{v}");
    assert_eq!(
        server.requests().len(),
        4,
        "one list refused, then 3 single prompts"
    );
    assert!(
        stderr(&o).contains("one prompt per request"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn llm_check_passes_a_good_server() {
    let server = completions_server(ToyModel::new(), true);
    let o = vigil(&[
        "llm",
        "check",
        "--backend",
        "openai",
        "--base-url",
        &server.base_url,
        "--model",
        "toy",
    ]);
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    let out = stdout(&o);
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines[0], "model: openai-completions:toy", "{out}");
    assert!(
        lines[1].starts_with("greedy-agreement     pass  3/3 probes pass"),
        "{out}"
    );
    assert!(lines[2].starts_with("normalisation        pass"), "{out}");
    assert!(lines[3].starts_with("verdict: PASS"), "{out}");
}

#[test]
fn llm_check_fails_a_server_with_shifted_logprobs() {
    let server = completions_server(ToyModel::new().with_shifted_logprobs(true), true);
    let args = [
        "llm",
        "check",
        "--backend",
        "openai",
        "--base-url",
        &server.base_url,
        "--model",
        "toy",
    ];
    let o = vigil(&args);
    assert_eq!(o.status.code(), Some(3), "{}\n{}", stdout(&o), stderr(&o));
    let out = stdout(&o);
    assert!(
        out.contains("greedy-agreement     FAIL  0/3 probes pass"),
        "{out}"
    );
    assert!(out.contains("verdict: FAIL (greedy-agreement)"), "{out}");
    assert!(
        stderr(&o)
            .contains("`openai-completions:toy` failed the scoring self-test (greedy-agreement)"),
        "{}",
        stderr(&o)
    );
    // --json: the report, and the same exit code.
    let o = vigil(&[&args[..], &["--json"]].concat());
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["passed"], false);
    assert_eq!(v["model"], "openai-completions:toy");
    assert_eq!(v["checks"][0]["name"], "greedy-agreement");
    assert_eq!(v["checks"][0]["passed"], false);
    assert_eq!(v["checks"][1]["passed"], true);
}

#[test]
fn llm_check_passes_the_local_model() {
    let o = vigil(&["llm", "check", "--json"]);
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["passed"], true, "{v}");
    let names: Vec<_> = v["checks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].clone())
        .collect();
    assert_eq!(names, vec!["greedy-agreement", "normalisation"], "{v}");
}
