//! The vision-language HTTP backends (OpenAI-compatible chat completions and Anthropic messages)
//! against a scripted local server: request shape, well-formed and malformed answers, retries, a
//! server that never answers, the request budget and API-key redaction.

mod common;

use std::str::FromStr as _;
use std::time::{Duration, Instant};

use base64::Engine as _;
use common::{Received, Reply, TestServer};
use serde_json::{Value, json};
use vigil_models::vlm::ANTHROPIC_VERSION;
use vigil_models::{
    AnthropicVision, FinishReason, HttpConfig, ModelError, OpenAiVision, VisionLanguageModel,
    VlmBackend, VlmConfig, VlmImage, VlmPart, VlmRequest, connect,
};

/// An edit that makes a config invalid.
type Edit = fn(&mut VlmConfig);

const KEY: &str = "sk-vlm-test-SECRET-4242";

/// Not a real PNG: any bytes do, including ones that are not valid UTF-8.
const IMAGE: &[u8] = &[0x89, b'P', b'N', b'G', 0, 1, 2, 0xff, 0xfe, 42];

fn config(backend: VlmBackend, server: &TestServer) -> VlmConfig {
    VlmConfig {
        backend,
        base_url: Some(server.base_url.clone()),
        model: "test-vlm".to_string(),
        api_key: Some(KEY.to_string()),
        timeout_secs: 2.0,
        max_retries: 2,
        backoff_secs: 0.01,
        max_backoff_secs: 0.05,
        max_requests: None,
        max_tokens: 64,
        temperature: 0.0,
    }
}

fn request() -> VlmRequest {
    VlmRequest {
        parts: vec![
            VlmPart::Text("Before the image.".to_string()),
            VlmPart::Image(VlmImage::png(IMAGE.to_vec())),
            VlmPart::Text("After the image: did the robot succeed?".to_string()),
        ],
        max_tokens: 77,
        temperature: 0.25,
    }
}

fn openai_ok() -> Reply {
    Reply::json(&json!({
        "id": "chatcmpl-1",
        "choices": [{
            "index": 0,
            "message": { "role": "assistant", "content": "Yes, it succeeded." },
            "finish_reason": "stop",
        }],
        "usage": { "prompt_tokens": 900, "completion_tokens": 5 },
    }))
}

fn anthropic_ok() -> Reply {
    Reply::json(&json!({
        "id": "msg_1",
        "type": "message",
        "role": "assistant",
        "content": [
            { "type": "text", "text": "Yes, " },
            { "type": "text", "text": "it succeeded." },
        ],
        "stop_reason": "end_turn",
        "usage": { "input_tokens": 900, "output_tokens": 6 },
    }))
}

fn ok(backend: VlmBackend) -> Reply {
    match backend {
        VlmBackend::OpenAi => openai_ok(),
        VlmBackend::Anthropic => anthropic_ok(),
    }
}

fn build(backend: VlmBackend, config: &VlmConfig) -> Box<dyn VisionLanguageModel> {
    assert_eq!(config.backend, backend);
    connect(config).unwrap()
}

fn header<'a>(req: &'a Received, name: &str) -> Option<&'a str> {
    req.headers
        .iter()
        .find(|(k, _)| k == name)
        .map(|(_, v)| v.as_str())
}

fn decode(data: &str) -> Vec<u8> {
    base64::engine::general_purpose::STANDARD
        .decode(data)
        .unwrap()
}

#[test]
fn openai_sends_the_request_shape() {
    let server = TestServer::start(vec![openai_ok()]);
    let vlm = build(VlmBackend::OpenAi, &config(VlmBackend::OpenAi, &server));
    assert_eq!(vlm.name(), "openai:test-vlm");
    vlm.ask(&request()).unwrap();
    let reqs = server.requests();
    assert_eq!(reqs.len(), 1);
    let req = &reqs[0];
    assert_eq!(req.line, "POST /v1/chat/completions HTTP/1.1");
    assert_eq!(
        header(req, "authorization"),
        Some(&*format!("Bearer {KEY}"))
    );
    assert_eq!(header(req, "x-api-key"), None);
    assert_eq!(header(req, "content-type"), Some("application/json"));
    let body = &req.body;
    assert_eq!(body["model"], "test-vlm");
    assert_eq!(body["max_tokens"], 77);
    assert_eq!(body["temperature"], 0.25);
    let messages = body["messages"].as_array().unwrap();
    assert_eq!(messages.len(), 1);
    assert_eq!(messages[0]["role"], "user");
    let content = messages[0]["content"].as_array().unwrap();
    assert_eq!(content.len(), 3, "{content:?}");
    assert_eq!(
        content[0],
        json!({ "type": "text", "text": "Before the image." })
    );
    assert_eq!(content[1]["type"], "image_url");
    let url = content[1]["image_url"]["url"].as_str().unwrap();
    let data = url.strip_prefix("data:image/png;base64,").unwrap();
    assert_eq!(decode(data), IMAGE);
    assert_eq!(
        content[2],
        json!({ "type": "text", "text": "After the image: did the robot succeed?" })
    );
}

#[test]
fn anthropic_sends_the_request_shape() {
    let server = TestServer::start(vec![anthropic_ok()]);
    let vlm = build(
        VlmBackend::Anthropic,
        &config(VlmBackend::Anthropic, &server),
    );
    assert_eq!(vlm.name(), "anthropic:test-vlm");
    vlm.ask(&request()).unwrap();
    let reqs = server.requests();
    assert_eq!(reqs.len(), 1);
    let req = &reqs[0];
    assert_eq!(req.line, "POST /v1/messages HTTP/1.1");
    assert_eq!(header(req, "x-api-key"), Some(KEY));
    assert_eq!(header(req, "anthropic-version"), Some(ANTHROPIC_VERSION));
    assert_eq!(ANTHROPIC_VERSION, "2023-06-01");
    assert_eq!(header(req, "authorization"), None);
    assert_eq!(header(req, "content-type"), Some("application/json"));
    let body = &req.body;
    assert_eq!(body["model"], "test-vlm");
    assert_eq!(body["max_tokens"], 77);
    assert_eq!(body["temperature"], 0.25);
    let messages = body["messages"].as_array().unwrap();
    assert_eq!(messages.len(), 1);
    assert_eq!(messages[0]["role"], "user");
    let content = messages[0]["content"].as_array().unwrap();
    assert_eq!(content.len(), 3, "{content:?}");
    assert_eq!(
        content[0],
        json!({ "type": "text", "text": "Before the image." })
    );
    assert_eq!(content[1]["type"], "image");
    let source = &content[1]["source"];
    assert_eq!(source["type"], "base64");
    assert_eq!(source["media_type"], "image/png");
    assert_eq!(decode(source["data"].as_str().unwrap()), IMAGE);
    assert_eq!(
        content[2],
        json!({ "type": "text", "text": "After the image: did the robot succeed?" })
    );
}

#[test]
fn openai_reads_a_well_formed_answer() {
    let server = TestServer::start(vec![openai_ok()]);
    let vlm = OpenAiVision::new(&config(VlmBackend::OpenAi, &server)).unwrap();
    let r = vlm.ask(&request()).unwrap();
    assert_eq!(r.text, "Yes, it succeeded.");
    assert_eq!(r.finish_reason, FinishReason::Stop);
    assert_eq!(r.output_tokens, Some(5));
    assert_eq!(r.attempts, 1);
    assert!(
        r.latency_secs > 0.0 && r.latency_secs < 2.0,
        "{}",
        r.latency_secs
    );

    // Content as an array of text parts, cut by the token limit, no usage.
    let server = TestServer::start(vec![Reply::json(&json!({
        "choices": [{
            "message": { "role": "assistant", "content": [
                { "type": "text", "text": "No" },
                { "type": "text", "text": ", it failed" },
            ]},
            "finish_reason": "length",
        }],
    }))]);
    let vlm = OpenAiVision::new(&config(VlmBackend::OpenAi, &server)).unwrap();
    let r = vlm.ask(&request()).unwrap();
    assert_eq!(r.text, "No, it failed");
    assert_eq!(r.finish_reason, FinishReason::Length);
    assert_eq!(r.output_tokens, None);
}

#[test]
fn anthropic_reads_a_well_formed_answer() {
    let server = TestServer::start(vec![anthropic_ok()]);
    let vlm = AnthropicVision::new(&config(VlmBackend::Anthropic, &server)).unwrap();
    let r = vlm.ask(&request()).unwrap();
    assert_eq!(r.text, "Yes, it succeeded.");
    assert_eq!(r.finish_reason, FinishReason::Stop);
    assert_eq!(r.output_tokens, Some(6));
    assert_eq!(r.attempts, 1);
    assert!(
        r.latency_secs > 0.0 && r.latency_secs < 2.0,
        "{}",
        r.latency_secs
    );

    // Non-text blocks are skipped; stop reasons map to finish reasons.
    for (stop, reason) in [
        ("stop_sequence", FinishReason::Stop),
        ("max_tokens", FinishReason::Length),
        ("refusal", FinishReason::Other),
    ] {
        let server = TestServer::start(vec![Reply::json(&json!({
            "content": [
                { "type": "thinking", "thinking": "hmm" },
                { "type": "text", "text": "Maybe" },
            ],
            "stop_reason": stop,
            "usage": { "output_tokens": 1 },
        }))]);
        let vlm = AnthropicVision::new(&config(VlmBackend::Anthropic, &server)).unwrap();
        let r = vlm.ask(&request()).unwrap();
        assert_eq!(
            (r.text.as_str(), r.finish_reason),
            ("Maybe", reason),
            "{stop}"
        );
    }
}

#[test]
fn vlm_malformed_json_is_a_typed_error_with_the_body() {
    for (backend, path) in [
        (VlmBackend::OpenAi, "/v1/chat/completions"),
        (VlmBackend::Anthropic, "/v1/messages"),
    ] {
        let server = TestServer::start(vec![Reply::Respond(
            200,
            vec![],
            "{\"choices\": [".to_string(),
        )]);
        let vlm = build(backend, &config(backend, &server));
        match vlm.ask(&request()).unwrap_err() {
            ModelError::MalformedResponse { url, body, reason } => {
                assert!(url.ends_with(path), "{url}");
                assert!(body.starts_with("{\"choices\""), "{body}");
                assert!(reason.contains("not JSON"), "{reason}");
            }
            other => panic!("{backend}: {other}"),
        }
    }
}

#[test]
fn vlm_json_without_the_text_is_malformed() {
    let cases: Vec<(VlmBackend, Value)> = vec![
        (VlmBackend::OpenAi, json!({ "error": "nope" })),
        (VlmBackend::OpenAi, json!({ "choices": [] })),
        (
            VlmBackend::OpenAi,
            json!({ "choices": [{ "message": { "role": "assistant", "content": null, "refusal": "no" } }] }),
        ),
        (
            VlmBackend::OpenAi,
            json!({ "choices": [{ "message": { "content": [{ "type": "text", "text": 3 }] } }] }),
        ),
        (
            VlmBackend::Anthropic,
            json!({ "type": "error", "error": { "type": "overloaded_error" } }),
        ),
        (VlmBackend::Anthropic, json!({ "content": "Yes" })),
        (
            VlmBackend::Anthropic,
            json!({ "content": [{ "type": "text" }], "stop_reason": "end_turn" }),
        ),
    ];
    for (backend, answer) in cases {
        let server = TestServer::start(vec![Reply::json(&answer)]);
        let vlm = build(backend, &config(backend, &server));
        let err = vlm.ask(&request()).unwrap_err();
        assert!(
            matches!(err, ModelError::MalformedResponse { .. }),
            "{backend} {answer}: {err}"
        );
    }
}

#[test]
fn vlm_rate_limit_is_retried_then_succeeds() {
    for backend in VlmBackend::ALL {
        let server = TestServer::start(vec![
            Reply::Respond(
                429,
                vec![("Retry-After".into(), "0.02".into())],
                "slow down".into(),
            ),
            ok(backend),
        ]);
        let vlm = build(backend, &config(backend, &server));
        let r = vlm.ask(&request()).unwrap();
        assert_eq!(r.attempts, 2, "{backend}");
        assert_eq!(r.text, "Yes, it succeeded.");
        assert!(r.latency_secs >= 0.02, "{backend}: {}", r.latency_secs);
        let reqs = server.requests();
        assert_eq!(reqs.len(), 2);
        assert_eq!(reqs[0].body, reqs[1].body, "the retry sends the same body");
    }
}

#[test]
fn vlm_server_errors_are_retried_then_reported() {
    for backend in VlmBackend::ALL {
        let server = TestServer::start(vec![Reply::status(500, "internal trouble")]);
        let c = config(backend, &server);
        let vlm = build(backend, &c);
        match vlm.ask(&request()).unwrap_err() {
            ModelError::HttpStatus {
                status,
                attempts,
                body,
                ..
            } => {
                assert_eq!((status, attempts), (500, c.max_retries + 1), "{backend}");
                assert_eq!(body, "internal trouble");
            }
            other => panic!("{backend}: {other}"),
        }
        assert_eq!(server.requests().len(), 3);
    }
}

#[test]
fn vlm_a_server_that_never_answers_times_out() {
    for backend in VlmBackend::ALL {
        let server = TestServer::start(vec![Reply::Hang]);
        let mut c = config(backend, &server);
        c.timeout_secs = 0.5;
        let vlm = build(backend, &c);
        let t = Instant::now();
        match vlm.ask(&request()).unwrap_err() {
            ModelError::Timeout { timeout_secs, .. } => assert_eq!(timeout_secs, 0.5),
            other => panic!("{backend}: {other}"),
        }
        let elapsed = t.elapsed();
        assert!(
            elapsed >= Duration::from_millis(400) && elapsed < Duration::from_secs(2),
            "{backend}: {elapsed:?}"
        );
        assert_eq!(server.requests().len(), 1, "timeouts are not retried");
    }
}

#[test]
fn vlm_budget_exhaustion_sends_nothing() {
    for backend in VlmBackend::ALL {
        // Two requests allowed: two answers, then the third is refused before it is sent.
        let server = TestServer::start(vec![ok(backend)]);
        let mut c = config(backend, &server);
        c.max_requests = Some(2);
        let vlm = build(backend, &c);
        vlm.ask(&request()).unwrap();
        vlm.ask(&request()).unwrap();
        match vlm.ask(&request()).unwrap_err() {
            ModelError::BudgetExhausted { limit } => assert_eq!(limit, 2),
            other => panic!("{backend}: {other}"),
        }
        assert_eq!(server.requests().len(), 2, "{backend}");

        // A budget of zero sends nothing at all.
        let server = TestServer::start(vec![ok(backend)]);
        let mut c = config(backend, &server);
        c.max_requests = Some(0);
        let vlm = build(backend, &c);
        assert!(matches!(
            vlm.ask(&request()),
            Err(ModelError::BudgetExhausted { limit: 0 })
        ));
        std::thread::sleep(Duration::from_millis(50));
        assert!(server.requests().is_empty(), "{backend}");

        // Retries count: with 2 allowed and a server failing, the third attempt is not sent.
        let server = TestServer::start(vec![Reply::status(503, "busy")]);
        let mut c = config(backend, &server);
        c.max_requests = Some(2);
        c.max_retries = 5;
        let vlm = build(backend, &c);
        assert!(matches!(
            vlm.ask(&request()),
            Err(ModelError::BudgetExhausted { limit: 2 })
        ));
        assert_eq!(server.requests().len(), 2, "{backend}");
    }
}

#[test]
fn vlm_invalid_requests_and_configs_are_refused_before_sending() {
    let server = TestServer::start(vec![openai_ok()]);
    let vlm = build(VlmBackend::OpenAi, &config(VlmBackend::OpenAi, &server));
    let mut r = request();
    r.max_tokens = 0;
    assert!(matches!(
        vlm.ask(&r),
        Err(ModelError::InvalidArgument {
            name: "max_tokens",
            ..
        })
    ));
    let mut r = request();
    r.temperature = -1.0;
    assert!(matches!(
        vlm.ask(&r),
        Err(ModelError::InvalidArgument {
            name: "temperature",
            ..
        })
    ));
    let mut r = request();
    r.parts.clear();
    assert!(matches!(
        vlm.ask(&r),
        Err(ModelError::InvalidArgument { name: "parts", .. })
    ));
    assert!(server.requests().is_empty());

    let cases: [(&str, Edit, &str); 7] = [
        ("timeout_secs", |c| c.timeout_secs = 0.0, "0"),
        ("timeout_secs", |c| c.timeout_secs = f64::INFINITY, "inf"),
        ("temperature", |c| c.temperature = f64::NAN, "NaN"),
        ("temperature", |c| c.temperature = -0.5, "-0.5"),
        ("max_tokens", |c| c.max_tokens = 0, "0"),
        ("model", |c| c.model = "  ".to_string(), "\"  \""),
        (
            "base_url",
            |c| c.base_url = Some("localhost:8000".into()),
            "localhost:8000",
        ),
    ];
    for (field, edit, value) in cases {
        let mut c = config(VlmBackend::Anthropic, &server);
        edit(&mut c);
        let Err(err) = connect(&c) else {
            panic!("{field} accepted")
        };
        match &err {
            ModelError::InvalidArgument { name, reason } => {
                assert_eq!(*name, field);
                assert!(reason.contains(value), "{reason}");
            }
            other => panic!("{field}: {other}"),
        }
    }
}

#[test]
fn vlm_config_defaults_and_serde() {
    let c = VlmConfig::default();
    assert_eq!(c.backend, VlmBackend::OpenAi);
    assert_eq!((c.base_url.as_deref(), c.model.as_str()), (None, ""));
    assert_eq!(c.timeout_secs, 120.0);
    assert_eq!(c.max_retries, 3);
    assert_eq!((c.backoff_secs, c.max_backoff_secs), (1.0, 30.0));
    assert_eq!(c.max_requests, None);
    assert_eq!((c.max_tokens, c.temperature), (1000, 0.0));

    // A file naming only the backend gets that backend's URL and model.
    let c: VlmConfig = serde_json::from_value(json!({ "backend": "anthropic" })).unwrap();
    assert_eq!(c.resolved_base_url(), "https://api.anthropic.com/v1");
    assert_eq!(c.resolved_model(), "claude-3-5-sonnet-latest");
    let c: VlmConfig = serde_json::from_value(json!({ "model": "gpt-4o-mini" })).unwrap();
    assert_eq!(c.resolved_model(), "gpt-4o-mini");
    assert_eq!(c.resolved_base_url(), "https://api.openai.com/v1");
    // Unknown fields and backends are errors.
    assert!(serde_json::from_value::<VlmConfig>(json!({ "modle": "x" })).is_err());
    assert!(serde_json::from_value::<VlmConfig>(json!({ "backend": "gemini" })).is_err());
    // The request helper copies the token budget and temperature.
    let r = c.request(vec![VlmPart::Text("hi".into())]);
    assert_eq!((r.max_tokens, r.temperature), (1000, 0.0));
}

#[test]
fn vlm_backend_from_str_lists_the_known_names() {
    assert_eq!(VlmBackend::from_str("openai").unwrap(), VlmBackend::OpenAi);
    assert_eq!(
        VlmBackend::from_str("anthropic").unwrap(),
        VlmBackend::Anthropic
    );
    assert_eq!(VlmBackend::Anthropic.to_string(), "anthropic");
    for bad in ["gemini", "", "open ai"] {
        let err = VlmBackend::from_str(bad).unwrap_err();
        assert!(
            matches!(err, ModelError::InvalidArgument { .. }),
            "{bad}: {err}"
        );
        let msg = err.to_string();
        assert!(
            msg.contains(&format!("{bad:?}"))
                && msg.contains("openai")
                && msg.contains("anthropic"),
            "{msg}"
        );
    }
}

#[test]
fn vlm_api_key_is_redacted_everywhere() {
    // Configs.
    let server = TestServer::start(vec![Reply::status(401, "invalid x-api-key")]);
    let mut http = HttpConfig::new(&server.base_url, "m");
    http.api_key = Some(KEY.to_string());
    let http_debug = format!("{http:?}");
    assert!(!http_debug.contains(KEY), "{http_debug}");
    assert!(
        http_debug.contains("api_key: Some(\"[redacted]\")"),
        "{http_debug}"
    );
    http.api_key = None;
    assert!(format!("{http:?}").contains("api_key: None"));

    for backend in VlmBackend::ALL {
        let c = config(backend, &server);
        let debug = format!("{c:?}");
        assert!(!debug.contains(KEY), "{debug}");
        assert!(debug.contains("api_key: Some(\"[redacted]\")"), "{debug}");
        assert!(format!("{c:#?}").contains("[redacted]"));
        let json = serde_json::to_string(&c).unwrap();
        assert!(!json.contains(KEY) && !json.contains("api_key"), "{json}");
    }

    // Backends.
    let openai = OpenAiVision::new(&config(VlmBackend::OpenAi, &server)).unwrap();
    let anthropic = AnthropicVision::new(&config(VlmBackend::Anthropic, &server)).unwrap();
    for debug in [
        format!("{openai:?}"),
        format!("{openai:#?}"),
        format!("{anthropic:?}"),
        format!("{anthropic:#?}"),
    ] {
        assert!(!debug.contains(KEY), "{debug}");
        assert!(debug.contains("[redacted]"), "{debug}");
    }

    // Errors: HTTP status, malformed answer, timeout, budget, connection, invalid config.
    let mut errors = Vec::new();
    errors.push(openai.ask(&request()).unwrap_err());
    errors.push(anthropic.ask(&request()).unwrap_err());
    let server = TestServer::start(vec![Reply::json(&json!({ "nothing": true }))]);
    for backend in VlmBackend::ALL {
        errors.push(
            build(backend, &config(backend, &server))
                .ask(&request())
                .unwrap_err(),
        );
    }
    let server = TestServer::start(vec![Reply::Hang]);
    let mut c = config(VlmBackend::Anthropic, &server);
    c.timeout_secs = 0.2;
    errors.push(
        build(VlmBackend::Anthropic, &c)
            .ask(&request())
            .unwrap_err(),
    );
    c.max_requests = Some(0);
    errors.push(
        build(VlmBackend::Anthropic, &c)
            .ask(&request())
            .unwrap_err(),
    );
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut c = config(VlmBackend::OpenAi, &server);
    c.base_url = Some(format!("http://127.0.0.1:{port}/v1"));
    errors.push(build(VlmBackend::OpenAi, &c).ask(&request()).unwrap_err());
    c.timeout_secs = -1.0;
    errors.push(connect(&c).err().unwrap());
    assert_eq!(errors.len(), 8);
    for err in &errors {
        for shown in [err.to_string(), format!("{err:?}")] {
            assert!(!shown.contains(KEY), "{shown}");
        }
    }
}
