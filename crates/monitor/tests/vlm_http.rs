//! The VLM monitor through the real HTTP backend against a local server playing the VLM: well-formed
//! answers, an answer without an assessment, malformed JSON, HTTP 429 and 500, a server that never
//! answers and a very slow one. The control loop never stalls, every fault is reported, STAC keeps
//! scoring every step, a failure verdict raises Sentinel's alarm when it arrives, and the API key
//! reaches the server but no record or error.

use std::sync::Arc;
use std::time::{Duration, Instant};

use serde_json::json;
use vigil_models::testing::{Reply, TestServer};
use vigil_models::{OpenAiVision, VlmBackend, VlmConfig, VlmImage};
use vigil_monitor::vlm::write_records;
use vigil_monitor::{
    Detector, Frame, Outcome, Sentinel, StacConfig, StacDetector, VlmMonitor, VlmMonitorConfig,
    VlmSchedule,
};

const KEY: &str = "sk-vigil-test-secret-0123";

fn chat(text: &str) -> Reply {
    Reply::json(&json!({
        "choices": [{ "index": 0, "message": { "role": "assistant", "content": text }, "finish_reason": "stop" }],
        "usage": { "completion_tokens": 42 },
    }))
}

fn frame(j: usize) -> Frame {
    Frame {
        inference_step: j,
        env_step: 8 * j,
        elapsed_secs: 0.8 * j as f64,
        image: VlmImage::png(vec![0x89, b'P', b'N', b'G', j as u8]),
    }
}

#[test]
fn every_fault_is_reported_and_the_loop_never_stalls() {
    let ok = chat(
        "Analysis: 4 out of 30 seconds, the block moves towards the goal.\nOverall assessment: ok",
    );
    let script = vec![
        ok.clone(),                                                               // query 1
        chat("Analysis: the block is pushed away.\nOverall assessment: failure"), // query 2
        chat("The robot pushes the block."), // query 3: no assessment
        Reply::Respond(200, vec![], "{\"choices\": [".to_owned()), // query 4: malformed JSON
        Reply::Respond(
            429,
            vec![("Retry-After".into(), "0".into())],
            "slow down".into(),
        ), // query 5 ...
        ok.clone(),                          // ... retried
        Reply::status(500, "internal"),      // query 6 ...
        Reply::status(500, "internal"),      // ... retried, still 500
        Reply::Hang,                         // query 7: times out
        ok.after(Duration::from_millis(400)), // query 8: slow but in time
    ];
    let server = TestServer::start(script);
    let backend = VlmConfig {
        base_url: Some(server.base_url.clone()),
        model: "test-vlm".to_owned(),
        api_key: Some(KEY.to_owned()),
        timeout_secs: 1.0,
        max_retries: 1,
        backoff_secs: 0.01,
        max_backoff_secs: 0.05,
        ..VlmConfig::new(VlmBackend::OpenAi)
    };
    let model = Arc::new(OpenAiVision::new(&backend).unwrap());
    let config = VlmMonitorConfig {
        schedule: VlmSchedule {
            every_inference_steps: Some(1),
            every_secs: None,
            at_fractions: vec![],
            at_end: false,
        },
        workers: 1, // requests reach the server in query order
        max_in_flight: 16,
        ..VlmMonitorConfig::default()
    };
    let vlm = VlmMonitor::new(model, config).unwrap();
    let stac = StacDetector::from_config(StacConfig::default(), 1e6).unwrap();
    let mut sentinel = Sentinel::new(stac, Some(vlm));
    let batch: Vec<f32> = (0..4 * 16 * 2)
        .map(|i| (i / 32) as f32 + (i % 2) as f32)
        .collect();

    // A 20 Hz control loop for 4 s: frames (and queries) for the first 9 steps, then polling only.
    let mut verdicts = Vec::new();
    let mut alarm = None;
    let mut slowest = Duration::ZERO;
    for j in 0..80 {
        let started = Instant::now();
        let v = sentinel
            .observe(&batch, 4, (j <= 8).then(|| frame(j)))
            .unwrap();
        slowest = slowest.max(started.elapsed());
        assert_eq!(v.stac.step, j, "STAC scores every step");
        assert!(j == 0 || v.stac.score.is_some());
        verdicts.extend(v.vlm);
        alarm = alarm.or(v.alarm);
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        slowest < Duration::from_millis(100),
        "a step took {slowest:?}"
    );
    assert_eq!(verdicts.len(), 8, "{verdicts:#?}");
    verdicts.sort_by_key(|v| v.query);
    let outcomes: Vec<Outcome> = verdicts.iter().map(|v| v.answers[0].outcome).collect();
    assert_eq!(
        outcomes,
        [
            Outcome::Ok,
            Outcome::Failure,
            Outcome::Unparseable,
            Outcome::Error,
            Outcome::Ok,
            Outcome::Error,
            Outcome::Error,
            Outcome::Ok
        ]
    );
    let error = |q: usize| verdicts[q].answers[0].error.clone().unwrap_or_default();
    assert!(
        error(3).contains("malformed") || error(3).contains("not JSON"),
        "{}",
        error(3)
    );
    assert_eq!(verdicts[4].answers[0].attempts, Some(2));
    assert!(error(5).contains("500"), "{}", error(5));
    assert!(error(6).contains("no response within 1 s"), "{}", error(6));
    assert!(verdicts[7].answers[0].latency_secs >= 0.4);
    let monitor = sentinel.vlm().unwrap();
    assert_eq!(monitor.faults(), 4);
    assert_eq!(monitor.skipped_queries(), 0);
    // The failure verdict of query 2 (issued at step 2) raised the alarm when it arrived.
    let alarm = alarm.expect("the VLM's failure verdict raises Sentinel's alarm");
    assert_eq!(alarm.detector, Detector::Vlm);
    assert!(alarm.inference_step >= 2);
    assert!(verdicts[1].failure && verdicts[1].inference_step == 2);

    // The key went to the server, and nowhere else.
    let requests = server.requests();
    assert!(requests.iter().all(|r| {
        r.headers
            .contains(&("authorization".to_owned(), format!("Bearer {KEY}")))
    }));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("vlm.jsonl");
    write_records(&path, &verdicts).unwrap();
    let recorded = std::fs::read_to_string(&path).unwrap();
    assert!(
        recorded.contains("Overall assessment: failure") && recorded.contains("frame_env_steps")
    );
    assert!(!recorded.contains(KEY), "the key leaked into the records");
    assert!(!format!("{monitor:?}").contains(KEY));
}
