//! The VLM monitor with in-process backends: its schedule, the frames it sends, majority votes,
//! faults, the in-flight limit, records, and Sentinel's STAC alarm while the VLM hangs. (The HTTP path
//! with a scripted server is `vlm_http.rs`.)

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use vigil_models::{
    FinishReason, ModelError, VisionLanguageModel, VlmImage, VlmPart, VlmRequest, VlmResponse,
};
use vigil_monitor::vlm::{first_failure, read_records, write_records};
use vigil_monitor::{
    Detector, Frame, Outcome, PromptTemplate, Sentinel, StacConfig, StacDetector, VlmMonitor,
    VlmMonitorConfig, VlmSchedule,
};

/// A backend that answers from a function of the request after a delay, counting requests.
struct Fake<F> {
    delay: Duration,
    answer: F,
    requests: AtomicUsize,
}

impl<F> Fake<F>
where
    F: Fn(&VlmRequest) -> Result<String, ModelError> + Send + Sync,
{
    fn new(delay: Duration, answer: F) -> Arc<Self> {
        Arc::new(Self {
            delay,
            answer,
            requests: AtomicUsize::new(0),
        })
    }
}

impl<F> VisionLanguageModel for Fake<F>
where
    F: Fn(&VlmRequest) -> Result<String, ModelError> + Send + Sync,
{
    fn name(&self) -> String {
        "fake".to_owned()
    }
    fn ask(&self, request: &VlmRequest) -> vigil_models::Result<VlmResponse> {
        self.requests.fetch_add(1, Ordering::SeqCst);
        std::thread::sleep(self.delay);
        Ok(VlmResponse {
            text: (self.answer)(request)?,
            finish_reason: FinishReason::Stop,
            output_tokens: Some(10),
            attempts: 1,
            latency_secs: self.delay.as_secs_f64(),
        })
    }
}

fn text_of(request: &VlmRequest) -> &str {
    match &request.parts[0] {
        VlmPart::Text(t) => t,
        VlmPart::Image(_) => panic!("the prompt text comes first"),
    }
}

fn images(request: &VlmRequest) -> usize {
    request
        .parts
        .iter()
        .filter(|p| matches!(p, VlmPart::Image(_)))
        .count()
}

/// Inference step `j` of a PushT-like episode: k = 8 env steps of 0.1 s.
fn frame(j: usize) -> Frame {
    Frame {
        inference_step: j,
        env_step: 8 * j,
        elapsed_secs: 0.8 * j as f64,
        image: VlmImage::png(vec![0x89, b'P', b'N', b'G', j as u8]),
    }
}

const OK: &str = "Questions: ...\nAnswers: ...\nAnalysis: 12 out of 30 seconds.\nOverall assessment: ok\n[end of output]";
const FAILURE: &str = "Analysis: the block is stuck.\nOverall assessment: failure";

#[test]
fn twice_per_episode_with_the_video_so_far_and_the_loop_never_waits() {
    let model = Fake::new(Duration::from_millis(300), |_: &VlmRequest| {
        Ok(OK.to_owned())
    });
    let mut monitor = VlmMonitor::new(model.clone(), VlmMonitorConfig::default()).unwrap();
    let started = Instant::now();
    let mut early = Vec::new();
    for j in 0..38 {
        early.extend(monitor.observe(frame(j)));
    }
    early.extend(monitor.finish());
    let loop_secs = started.elapsed().as_secs_f64();
    // Both queries were sent to worker threads; the loop did not wait for a 0.3 s answer.
    assert!(loop_secs < 0.25, "observe blocked for {loop_secs} s");
    assert!(early.is_empty());
    let mut verdicts = monitor.wait(Duration::from_secs(10));
    verdicts.sort_by_key(|v| v.query);
    assert_eq!(verdicts.len(), 2);
    assert_eq!(model.requests.load(Ordering::SeqCst), 2);
    // Half-way: the first frame with elapsed >= 15 s is inference step 19 (15.2 s).
    let mid = &verdicts[0];
    assert_eq!((mid.trigger.as_str(), mid.inference_step), ("fraction", 19));
    assert_eq!(
        mid.frame_env_steps,
        (0..=19).map(|j| 8 * j).collect::<Vec<_>>()
    );
    assert!(
        mid.answers[0]
            .prompt
            .contains("The current elapsed time is 15.2 seconds.")
    );
    // At the end: 38 frames, subsampled to 32 keeping the first and the last.
    let end = &verdicts[1];
    assert_eq!((end.trigger.as_str(), end.inference_step), ("end", 37));
    assert_eq!(end.frame_env_steps.len(), 32);
    assert_eq!(end.frame_env_steps.first(), Some(&0));
    assert_eq!(end.frame_env_steps.last(), Some(&(8 * 37)));
    assert!(end.frame_env_steps.windows(2).all(|w| w[0] < w[1]));
    assert!(
        verdicts
            .iter()
            .all(|v| !v.failure && v.answers[0].outcome == Outcome::Ok)
    );
    assert!(first_failure(&verdicts).is_none());
    assert_eq!(monitor.faults(), 0);
}

#[test]
fn frames_follow_the_stride_and_image_qa_sees_the_last_frame_only() {
    let seen = Arc::new(std::sync::Mutex::new(Vec::new()));
    let log = Arc::clone(&seen);
    let model = Fake::new(Duration::ZERO, move |r: &VlmRequest| {
        log.lock()
            .unwrap()
            .push((text_of(r).contains("most recent image frame"), images(r)));
        Ok(OK.to_owned())
    });
    let config = VlmMonitorConfig {
        templates: vec![PromptTemplate::VideoQa, PromptTemplate::ImageQa],
        frame_stride: 2,
        schedule: VlmSchedule {
            every_inference_steps: Some(5),
            every_secs: None,
            at_fractions: vec![],
            at_end: false,
        },
        ..VlmMonitorConfig::default()
    };
    let mut monitor = VlmMonitor::new(model, config).unwrap();
    // A fast answer may come back from the last `observe` already (it polls after issuing).
    let mut verdicts = Vec::new();
    for j in 0..=5 {
        verdicts.extend(monitor.observe(frame(j)));
    }
    verdicts.extend(monitor.wait(Duration::from_secs(10)));
    assert_eq!(verdicts.len(), 1);
    // Stride 2 keeps steps 0, 2, 4, plus the latest (5).
    assert_eq!(verdicts[0].frame_env_steps, vec![0, 16, 32, 40]);
    let mut seen = seen.lock().unwrap().clone();
    seen.sort_unstable();
    assert_eq!(seen, vec![(false, 4), (true, 1)]);
}

fn ensemble_answer(r: &VlmRequest, success: &str, goal: &str, plain: &str) -> String {
    let text = text_of(r);
    if text.contains("example video that shows") {
        success.to_owned()
    } else if text.contains("several example images") {
        goal.to_owned()
    } else {
        plain.to_owned()
    }
}

fn ensemble_monitor<F>(model: Arc<Fake<F>>, unparseable_as_failure: bool) -> VlmMonitor
where
    F: Fn(&VlmRequest) -> Result<String, ModelError> + Send + Sync + 'static,
{
    let config = VlmMonitorConfig {
        templates: vec![
            PromptTemplate::VideoQa,
            PromptTemplate::VideoQaSuccessVideo,
            PromptTemplate::VideoQaGoalImages,
        ],
        schedule: VlmSchedule {
            every_inference_steps: None,
            every_secs: None,
            at_fractions: vec![],
            at_end: true,
        },
        unparseable_as_failure,
        ..VlmMonitorConfig::default()
    };
    let example = vec![VlmImage::png(vec![1, 2, 3]); 3];
    VlmMonitor::with_examples(model, config, example.clone(), example).unwrap()
}

fn one_query(monitor: &mut VlmMonitor) -> vigil_monitor::VlmVerdict {
    // A fast answer may come back from `finish` already (it returns what has completed).
    let mut v = Vec::new();
    for j in 0..4 {
        v.extend(monitor.observe(frame(j)));
    }
    v.extend(monitor.finish());
    v.extend(monitor.wait(Duration::from_secs(10)));
    assert_eq!(v.len(), 1);
    v.remove(0)
}

#[test]
fn an_ensemble_votes_by_majority_and_unparseable_counts_as_configured() {
    let model = Fake::new(Duration::from_millis(20), |r: &VlmRequest| {
        Ok(ensemble_answer(r, OK, FAILURE, FAILURE))
    });
    let v = one_query(&mut ensemble_monitor(model, false));
    let outcomes: Vec<Outcome> = v.answers.iter().map(|a| a.outcome).collect();
    assert_eq!(
        outcomes,
        vec![Outcome::Failure, Outcome::Ok, Outcome::Failure]
    );
    assert_eq!((v.failure_votes, v.failure), (2, true));
    // The example images come before the current video, each labelled.
    let model = Fake::new(Duration::ZERO, |r: &VlmRequest| {
        if text_of(r).contains("example video that shows") {
            let labels: Vec<&str> = r
                .parts
                .iter()
                .filter_map(|p| match p {
                    VlmPart::Text(t) => Some(t.as_str()),
                    VlmPart::Image(_) => None,
                })
                .skip(1)
                .collect();
            assert_eq!(
                labels,
                ["Example video of a successful execution:", "Current video:"]
            );
            assert_eq!(images(r), 3 + 4);
        }
        Ok(OK.to_owned())
    });
    assert!(!one_query(&mut ensemble_monitor(model, false)).failure);

    let unclear = "The robot seems fine, I think.";
    let answers = |r: &VlmRequest| Ok(ensemble_answer(r, OK, unclear, FAILURE));
    let v = one_query(&mut ensemble_monitor(
        Fake::new(Duration::ZERO, answers),
        false,
    ));
    assert_eq!(v.answers[2].outcome, Outcome::Unparseable);
    assert_eq!(v.answers[2].response.as_deref(), Some(unclear));
    assert_eq!((v.failure_votes, v.failure, v.faults()), (1, false, 1));
    let v = one_query(&mut ensemble_monitor(
        Fake::new(Duration::ZERO, answers),
        true,
    ));
    assert_eq!((v.failure_votes, v.failure), (2, true));
}

/// A backend with a bug.
struct Panics;

impl VisionLanguageModel for Panics {
    fn name(&self) -> String {
        "panics".to_owned()
    }
    fn ask(&self, _: &VlmRequest) -> vigil_models::Result<VlmResponse> {
        panic!("backend bug")
    }
}

#[test]
fn errors_and_panics_are_reported_and_never_raise_an_alarm() {
    let model = Fake::new(Duration::ZERO, |_: &VlmRequest| {
        Err(ModelError::Timeout {
            url: "http://127.0.0.1:9/v1/chat/completions".to_owned(),
            timeout_secs: 1.0,
        })
    });
    let mut monitor = ensemble_monitor(model, true);
    let v = one_query(&mut monitor);
    assert!(!v.failure);
    assert!(v.answers.iter().all(|a| {
        a.outcome == Outcome::Error
            && a.error
                .as_deref()
                .is_some_and(|e| e.contains("no response within 1 s"))
    }));
    assert_eq!(monitor.faults(), 3);

    let config = VlmMonitorConfig {
        workers: 1,
        ..VlmMonitorConfig::default()
    };
    let mut monitor = VlmMonitor::new(Arc::new(Panics), config).unwrap();
    // Two episodes: the worker survives the first panic and answers the later queries too.
    let mut verdicts = Vec::new();
    for _ in 0..2 {
        for j in 0..38 {
            verdicts.extend(monitor.observe(frame(j)));
        }
        verdicts.extend(monitor.finish());
        verdicts.extend(monitor.wait(Duration::from_secs(10)));
        monitor.reset();
    }
    assert_eq!(verdicts.len(), 4);
    assert!(verdicts.iter().all(|v| !v.failure
        && v.answers[0].error.as_deref() == Some("the VLM backend `panics` panicked")));
    assert_eq!(monitor.faults(), 4);
}

#[test]
fn queries_beyond_the_in_flight_limit_are_skipped_not_queued() {
    let model = Fake::new(Duration::from_millis(1500), |_: &VlmRequest| {
        Ok(FAILURE.to_owned())
    });
    let config = VlmMonitorConfig {
        schedule: VlmSchedule {
            every_inference_steps: Some(1),
            every_secs: None,
            at_fractions: vec![],
            at_end: false,
        },
        max_in_flight: 1,
        ..VlmMonitorConfig::default()
    };
    let mut monitor = VlmMonitor::new(model.clone(), config).unwrap();
    let started = Instant::now();
    for j in 0..6 {
        assert!(monitor.observe(frame(j)).is_empty());
    }
    assert!(started.elapsed() < Duration::from_millis(500));
    assert_eq!((monitor.in_flight(), monitor.skipped_queries()), (1, 4));
    let v = monitor.wait(Duration::from_secs(10));
    assert_eq!(v.len(), 1);
    assert!(v[0].failure && v[0].inference_step == 1);
    assert_eq!(model.requests.load(Ordering::SeqCst), 1);
}

#[test]
fn verdicts_are_recorded_as_json_lines() {
    let model = Fake::new(Duration::ZERO, |r: &VlmRequest| {
        Ok(ensemble_answer(r, OK, FAILURE, "no verdict here"))
    });
    let v = one_query(&mut ensemble_monitor(model, false));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("vlm.jsonl");
    write_records(&path, std::slice::from_ref(&v)).unwrap();
    assert_eq!(read_records(&path).unwrap(), vec![v]);
    std::fs::write(&path, "{\"episode\": 0}\n").unwrap();
    let err = read_records(&path).unwrap_err().to_string();
    assert!(err.contains("vlm.jsonl:1"), "{err}");
}

#[test]
fn stac_alarms_on_time_while_the_vlm_hangs() {
    let hanging = Fake::new(Duration::from_secs(3), |_: &VlmRequest| {
        Ok(FAILURE.to_owned())
    });
    let config = VlmMonitorConfig {
        schedule: VlmSchedule {
            every_inference_steps: Some(1),
            every_secs: None,
            at_fractions: vec![],
            at_end: false,
        },
        ..VlmMonitorConfig::default()
    };
    let vlm = VlmMonitor::new(hanging, config).unwrap();
    let stac = StacDetector::from_config(StacConfig::default(), 0.5).unwrap();
    let mut sentinel = Sentinel::new(stac, Some(vlm));
    // B = 4 chunks of h = 16, A = 2, constant in time (consecutive overlaps coincide), then jumps of
    // 50 px per step from step 4 on.
    let batch = |offset: f32| -> Vec<f32> {
        (0..4 * 16 * 2)
            .map(|i| offset + (i / 32) as f32 + (i % 2) as f32)
            .collect()
    };
    let started = Instant::now();
    let mut alarm = None;
    for j in 0..8 {
        let offset = if j < 4 { 0.0 } else { 50.0 * j as f32 };
        let verdict = sentinel.observe(&batch(offset), 4, Some(frame(j))).unwrap();
        alarm = alarm.or(verdict.alarm);
    }
    assert!(
        started.elapsed() < Duration::from_secs(1),
        "the loop waited on the VLM"
    );
    let alarm = alarm.expect("STAC alarms");
    assert_eq!((alarm.detector, alarm.inference_step), (Detector::Stac, 4));
    assert!(sentinel.vlm().is_some_and(|v| v.in_flight() > 0));
}

#[test]
fn a_schedule_in_robot_seconds_ignores_the_time_limit_and_queries_the_final_frame() {
    // Frames 0.8 s apart; every 2 s of robot time: queries when the elapsed time first reaches 2, 4
    // and 6 s (frames 3, 5 and 8), then the final frame (9), whatever the time limit.
    let model = Fake::new(Duration::ZERO, |_: &VlmRequest| Ok(OK.to_owned()));
    for limit in [30.0, 300.0] {
        let mut config = VlmMonitorConfig {
            schedule: VlmSchedule::every_secs(2.0),
            max_in_flight: 8,
            ..VlmMonitorConfig::default()
        };
        config.task.time_limit_secs = limit;
        let mut monitor = VlmMonitor::new(model.clone(), config).unwrap();
        let mut verdicts = Vec::new();
        for j in 0..10 {
            verdicts.extend(monitor.observe(frame(j)));
        }
        verdicts.extend(monitor.finish());
        verdicts.extend(monitor.wait(Duration::from_secs(10)));
        let mut steps: Vec<usize> = verdicts.iter().map(|v| v.inference_step).collect();
        steps.sort_unstable();
        assert_eq!(steps, [3, 5, 8, 9], "time limit {limit}");
    }
    let bad = VlmMonitorConfig {
        schedule: VlmSchedule::every_secs(0.0),
        ..VlmMonitorConfig::default()
    };
    assert!(
        bad.validate()
            .unwrap_err()
            .to_string()
            .contains("every_secs")
    );
}
