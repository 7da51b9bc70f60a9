//! The OpenAI-compatible HTTP backends against a scripted local server: well-formed answers,
//! malformed JSON, 429 with Retry-After, 500, a server that never answers, a server that takes one
//! prompt per request, and the scoring self-test against a server with shifted log-probabilities.

mod common;

use std::time::{Duration, Instant};

use common::{Reply, TestServer};
use serde_json::json;
use vigil_models::check::{self, CheckConfig, check_scoring, require_passing};
use vigil_models::testing::{ToyModel, completions_server};
use vigil_models::{
    ChatScoring, FinishReason, HttpConfig, LanguageModel, ModelError, OpenAiChat, OpenAiCompletions,
};

fn config(server: &TestServer) -> HttpConfig {
    let mut c = HttpConfig::new(&server.base_url, "test-model");
    c.api_key = Some("sk-test".to_string());
    c.timeout_secs = 2.0;
    c.max_retries = 2;
    c.backoff_secs = 0.01;
    c.max_backoff_secs = 0.2;
    c
}

/// An echoed completion of `text` split into `tokens` (with the generated token after them).
fn echo_choice(index: usize, tokens: &[&str], logprobs: &[Option<f64>]) -> serde_json::Value {
    let mut offsets = Vec::new();
    let mut at = 0;
    for t in tokens {
        offsets.push(at);
        at += t.chars().count();
    }
    json!({
        "index": index,
        "text": tokens.concat(),
        "logprobs": { "tokens": tokens, "token_logprobs": logprobs, "text_offset": offsets },
        "finish_reason": "length",
    })
}

#[test]
fn completions_generate_sends_the_request_and_reads_the_text() {
    let server = TestServer::start(vec![Reply::json(&json!({
        "choices": [{ "index": 0, "text": " Paris.\nQ:", "finish_reason": "stop" }],
        "usage": { "completion_tokens": 3 },
    }))]);
    let lm = OpenAiCompletions::new(config(&server)).unwrap();
    let g = lm
        .generate("The capital of France is", &["\nQ:".to_string()], 8, 0.0)
        .unwrap();
    assert_eq!(g.text, " Paris.");
    assert_eq!(g.tokens, Some(3));
    assert_eq!(g.finish_reason, FinishReason::Stop);
    let req = &server.requests()[0];
    assert_eq!(req.line, "POST /v1/completions HTTP/1.1");
    assert!(
        req.headers
            .contains(&("authorization".into(), "Bearer sk-test".into()))
    );
    assert_eq!(req.body["model"], "test-model");
    assert_eq!(req.body["prompt"], "The capital of France is");
    assert_eq!(req.body["max_tokens"], 8);
    assert_eq!(req.body["stop"], json!(["\nQ:"]));
}

#[test]
fn completions_score_sums_the_continuation_tokens_only() {
    // prompt "Executed action:" = ["Executed", " action", ":"]; continuations " pick(hook)" and " pull".
    let server = TestServer::start(vec![Reply::json(&json!({
        "choices": [
            echo_choice(1, &["Executed", " action", ":", " pull", "\n"],
                        &[None, Some(-3.0), Some(-0.5), Some(-2.0), Some(-0.1)]),
            echo_choice(0, &["Executed", " action", ":", " pick", "(", "hook", ")", "\n"],
                        &[None, Some(-3.0), Some(-0.5), Some(-1.0), Some(-0.25), Some(-0.5), Some(-0.125), Some(-9.0)]),
        ],
    }))]);
    let lm = OpenAiCompletions::new(config(&server)).unwrap();
    let cands = vec![" pick(hook)".to_string(), " pull".to_string()];
    let s = lm.score_detailed("Executed action:", &cands).unwrap();
    assert_eq!(s[0].tokens, vec![" pick", "(", "hook", ")"]);
    assert_eq!(s[0].logprob, -1.875);
    assert_eq!(s[1].tokens, vec![" pull"]);
    assert_eq!(s[1].logprob, -2.0);
    let body = &server.requests()[0].body;
    assert_eq!(
        body["prompt"],
        json!(["Executed action: pick(hook)", "Executed action: pull"])
    );
    assert_eq!(
        (body["echo"].clone(), body["logprobs"].clone()),
        (json!(true), json!(1))
    );
}

#[test]
fn completions_score_without_logprobs_is_malformed() {
    let server = TestServer::start(vec![Reply::json(&json!({
        "choices": [{ "index": 0, "text": "x" }],
    }))]);
    let lm = OpenAiCompletions::new(config(&server)).unwrap();
    let err = lm.score("p", &["x".to_string()]).unwrap_err();
    assert!(matches!(err, ModelError::MalformedResponse { .. }), "{err}");
    assert!(err.to_string().contains("logprobs"), "{err}");
}

#[test]
fn malformed_json_is_a_typed_error_with_the_body() {
    let server = TestServer::start(vec![Reply::Respond(
        200,
        vec![],
        "{\"choices\": [".to_string(),
    )]);
    let lm = OpenAiCompletions::new(config(&server)).unwrap();
    match lm.generate("p", &[], 4, 0.0).unwrap_err() {
        ModelError::MalformedResponse { url, body, .. } => {
            assert!(url.ends_with("/v1/completions"), "{url}");
            assert!(body.starts_with("{\"choices\""), "{body}");
        }
        other => panic!("{other}"),
    }
    // Well-formed JSON without the expected fields is malformed too.
    let server = TestServer::start(vec![Reply::json(&json!({ "error": "nope" }))]);
    let lm = OpenAiCompletions::new(config(&server)).unwrap();
    assert!(matches!(
        lm.generate("p", &[], 4, 0.0),
        Err(ModelError::MalformedResponse { .. })
    ));
}

#[test]
fn rate_limits_are_retried_with_retry_after_then_succeed() {
    let ok = Reply::json(&json!({ "choices": [{ "text": "ok", "finish_reason": "length" }] }));
    let server = TestServer::start(vec![
        Reply::Respond(
            429,
            vec![("Retry-After".into(), "0.1".into())],
            "slow down".into(),
        ),
        ok,
    ]);
    let lm = OpenAiCompletions::new(config(&server)).unwrap();
    let t = Instant::now();
    let g = lm.generate("p", &[], 4, 0.0).unwrap();
    assert_eq!(g.text, "ok");
    assert!(
        t.elapsed() >= Duration::from_millis(100),
        "Retry-After honoured"
    );
    assert_eq!(server.requests().len(), 2);
}

#[test]
fn persistent_rate_limits_give_a_typed_error_after_bounded_retries() {
    let server = TestServer::start(vec![Reply::Respond(
        429,
        vec![("Retry-After".into(), "5".into())],
        "slow down".into(),
    )]);
    let lm = OpenAiCompletions::new(config(&server)).unwrap();
    let t = Instant::now();
    match lm.generate("p", &[], 4, 0.0).unwrap_err() {
        ModelError::RateLimited {
            attempts,
            retry_after_secs,
            ..
        } => {
            assert_eq!(attempts, 3);
            assert_eq!(retry_after_secs, Some(5.0));
        }
        other => panic!("{other}"),
    }
    // Waits are capped by max_backoff_secs (0.2 s), not the server's 5 s.
    assert!(t.elapsed() < Duration::from_secs(2));
    assert_eq!(server.requests().len(), 3);
}

#[test]
fn server_errors_are_retried_then_reported_with_status_and_body() {
    let server = TestServer::start(vec![Reply::status(500, "internal trouble")]);
    let lm = OpenAiCompletions::new(config(&server)).unwrap();
    match lm.generate("p", &[], 4, 0.0).unwrap_err() {
        ModelError::HttpStatus {
            status,
            attempts,
            body,
            ..
        } => {
            assert_eq!((status, attempts), (500, 3));
            assert_eq!(body, "internal trouble");
        }
        other => panic!("{other}"),
    }
    // A 4xx other than 429 is not retried.
    let server = TestServer::start(vec![Reply::status(401, "bad key")]);
    let lm = OpenAiCompletions::new(config(&server)).unwrap();
    assert!(matches!(
        lm.generate("p", &[], 4, 0.0),
        Err(ModelError::HttpStatus {
            status: 401,
            attempts: 1,
            ..
        })
    ));
    assert_eq!(server.requests().len(), 1);
}

#[test]
fn a_server_that_never_answers_times_out() {
    let server = TestServer::start(vec![Reply::Hang]);
    let mut c = config(&server);
    c.timeout_secs = 0.3;
    let lm = OpenAiCompletions::new(c).unwrap();
    let t = Instant::now();
    match lm.generate("p", &[], 4, 0.0).unwrap_err() {
        ModelError::Timeout { timeout_secs, .. } => assert_eq!(timeout_secs, 0.3),
        other => panic!("{other}"),
    }
    assert!(t.elapsed() < Duration::from_secs(3));
}

#[test]
fn connection_refused_is_a_connection_error() {
    // Bind and drop a listener to get a port nobody listens on.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let lm = OpenAiCompletions::new(HttpConfig::new(format!("http://127.0.0.1:{port}/v1"), "m"))
        .unwrap();
    assert!(matches!(
        lm.generate("p", &[], 4, 0.0),
        Err(ModelError::Connection { .. })
    ));
}

#[test]
fn chat_generates_and_refuses_to_score_by_default() {
    let server = TestServer::start(vec![Reply::json(&json!({
        "choices": [{ "index": 0, "message": { "role": "assistant", "content": "Paris" }, "finish_reason": "stop" }],
        "usage": { "completion_tokens": 1 },
    }))]);
    let lm = OpenAiChat::new(config(&server), ChatScoring::Unsupported).unwrap();
    let g = lm.generate("Capital of France?", &[], 8, 0.0).unwrap();
    assert_eq!(g.text, "Paris");
    let req = &server.requests()[0];
    assert_eq!(req.line, "POST /v1/chat/completions HTTP/1.1");
    assert_eq!(req.body["messages"][0]["content"], "Capital of France?");
    assert!(matches!(
        lm.score("p", &["a".to_string()]),
        Err(ModelError::ScoringUnsupported { .. })
    ));
    assert_eq!(
        server.requests().len(),
        1,
        "no request for an unsupported score"
    );
}

#[test]
fn chat_multiple_choice_scoring_reads_the_option_numbers() {
    let server = TestServer::start(vec![Reply::json(&json!({
        "choices": [{
            "index": 0,
            "message": { "role": "assistant", "content": "2" },
            "logprobs": { "content": [{ "token": "2", "logprob": -0.2, "top_logprobs": [
                { "token": "2", "logprob": -0.2 },
                { "token": " 2", "logprob": -3.0 },
                { "token": "1", "logprob": -1.8 },
                { "token": "The", "logprob": -6.0 },
            ]}]},
        }],
    }))]);
    let lm = OpenAiChat::new(config(&server), ChatScoring::MultipleChoice).unwrap();
    let cands = vec![
        "pick(hook)".to_string(),
        "pull(box, hook)".to_string(),
        "push".to_string(),
    ];
    let s = lm.score("Executed action:", &cands).unwrap();
    assert!((s[0] - -1.8).abs() < 1e-12);
    let expected = ((-0.2f64).exp() + (-3.0f64).exp()).ln();
    assert!((s[1] - expected).abs() < 1e-12);
    assert_eq!(
        s[2], -6.0,
        "a missing option gets the smallest listed log-probability"
    );
    let body = &server.requests()[0].body;
    let q = body["messages"][0]["content"].as_str().unwrap();
    assert!(
        q.contains("1. pick(hook)\n2. pull(box, hook)\n3. push\n"),
        "{q}"
    );
    assert_eq!(body["top_logprobs"], 20);
}

fn prompts_sent(server: &TestServer) -> Vec<serde_json::Value> {
    server
        .requests()
        .into_iter()
        .map(|r| r.body["prompt"].clone())
        .collect()
}

#[test]
fn a_server_refusing_lists_is_scored_one_prompt_per_request_from_then_on() {
    let cands: Vec<String> = [" 4", " 5", " the end"].map(String::from).to_vec();
    let lists = completions_server(ToyModel::new(), false);
    let expected = OpenAiCompletions::new(config(&lists))
        .unwrap()
        .score_detailed("Count: 1, 2, 3,", &cands)
        .unwrap();
    assert_eq!(
        lists.requests().len(),
        1,
        "a list-capable server gets one request"
    );

    let singles = completions_server(ToyModel::new(), true);
    let lm = OpenAiCompletions::new(config(&singles)).unwrap();
    assert!(!lm.one_prompt_per_request());
    let t = Instant::now();
    let first = lm.score_detailed("Count: 1, 2, 3,", &cands).unwrap();
    assert_eq!(
        first, expected,
        "the same scores as from the list-capable server"
    );
    assert!(lm.one_prompt_per_request());
    // The 500 to the list is not retried (max_retries is 2): one list, then one request per prompt.
    let sent = prompts_sent(&singles);
    assert_eq!(sent.len(), 4, "{sent:?}");
    assert!(sent[0].is_array());
    assert_eq!(sent[1], json!("Count: 1, 2, 3, 4"));
    assert!(
        sent[1..].iter().all(serde_json::Value::is_string),
        "{sent:?}"
    );
    assert!(
        t.elapsed() < Duration::from_secs(1),
        "no backoff before falling back"
    );

    // Later calls, and clones, send no list.
    let again = lm
        .clone()
        .score_detailed("Count: 1, 2, 3,", &cands)
        .unwrap();
    assert_eq!(again, expected);
    let sent = prompts_sent(&singles);
    assert_eq!(sent.len(), 7, "{sent:?}");
    assert!(
        sent[4..].iter().all(serde_json::Value::is_string),
        "{sent:?}"
    );
}

#[test]
fn fewer_choices_than_prompts_also_falls_back() {
    let one = |tokens: &[&str], lps: &[Option<f64>]| {
        Reply::json(&json!({ "choices": [echo_choice(0, tokens, lps)] }))
    };
    let server = TestServer::start(vec![
        // A list of two prompts answered with the first only.
        one(&["Say", " yes", "\n"], &[None, Some(-0.5), Some(-1.0)]),
        one(&["Say", " yes", "\n"], &[None, Some(-0.5), Some(-1.0)]),
        one(&["Say", " no", "\n"], &[None, Some(-2.5), Some(-1.0)]),
    ]);
    let lm = OpenAiCompletions::new(config(&server)).unwrap();
    let s = lm.score("Say", &[" yes".into(), " no".into()]).unwrap();
    assert_eq!(s, vec![-0.5, -2.5]);
    assert!(lm.one_prompt_per_request());
    let sent = prompts_sent(&server);
    assert_eq!(
        sent,
        vec![
            json!(["Say yes", "Say no"]),
            json!("Say yes"),
            json!("Say no")
        ]
    );
}

#[test]
fn rate_limits_and_gateway_errors_on_a_list_are_retried_not_a_fallback() {
    let ok = Reply::json(&json!({ "choices": [
        echo_choice(0, &["Say", " yes"], &[None, Some(-0.5)]),
        echo_choice(1, &["Say", " no"], &[None, Some(-2.5)]),
    ]}));
    let server = TestServer::start(vec![
        Reply::status(429, "slow down"),
        Reply::status(503, "overloaded"),
        ok,
    ]);
    let lm = OpenAiCompletions::new(config(&server)).unwrap();
    let s = lm.score("Say", &[" yes".into(), " no".into()]).unwrap();
    assert_eq!(s, vec![-0.5, -2.5]);
    assert!(!lm.one_prompt_per_request());
    assert!(
        prompts_sent(&server)
            .iter()
            .all(serde_json::Value::is_array)
    );
    // A 401 is the same for one prompt: reported at once, no fallback.
    let server = TestServer::start(vec![Reply::status(401, "bad key")]);
    let lm = OpenAiCompletions::new(config(&server)).unwrap();
    assert!(matches!(
        lm.score("Say", &[" yes".into(), " no".into()]),
        Err(ModelError::HttpStatus { status: 401, .. })
    ));
    assert_eq!(server.requests().len(), 1);
    assert!(!lm.one_prompt_per_request());
}

#[test]
fn a_server_failing_single_prompts_too_reports_that_error_and_is_not_marked() {
    let server = TestServer::start(vec![Reply::status(500, "broken")]);
    let lm = OpenAiCompletions::new(config(&server)).unwrap();
    match lm.score("Say", &[" yes".into(), " no".into()]).unwrap_err() {
        ModelError::HttpStatus {
            status, attempts, ..
        } => assert_eq!((status, attempts), (500, 3), "the single prompt is retried"),
        other => panic!("{other}"),
    }
    // One list (not retried), then the first single prompt with its 2 retries.
    assert_eq!(server.requests().len(), 4);
    assert!(!lm.one_prompt_per_request());
}

#[test]
fn the_scoring_check_passes_a_good_server_and_fails_a_shifted_one() {
    let toy = ToyModel::new();
    let good = completions_server(toy, true);
    let lm = OpenAiCompletions::new(config(&good)).unwrap();
    let report = check_scoring(&lm, Some(&toy), &CheckConfig::default()).unwrap();
    assert!(report.passed, "{report:#?}");
    assert_eq!(report.model, "openai-completions:test-model");
    assert!(
        lm.one_prompt_per_request(),
        "the check went through the fallback"
    );

    let shifted = completions_server(toy.with_shifted_logprobs(true), true);
    let lm = OpenAiCompletions::new(config(&shifted)).unwrap();
    let report = check_scoring(&lm, Some(&toy), &CheckConfig::default()).unwrap();
    assert!(!report.passed, "{report:#?}");
    let failed = report.failed();
    assert_eq!(
        failed,
        vec![check::GREEDY_AGREEMENT, check::REFERENCE_AGREEMENT],
        "{report:#?}"
    );
    let err = require_passing(&report).unwrap_err();
    assert!(matches!(err, ModelError::CheckFailed { .. }));
    assert!(
        err.to_string()
            .contains("failed the scoring self-test (greedy-agreement, reference-agreement)"),
        "{err}"
    );
}
