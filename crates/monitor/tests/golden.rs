//! The library reproduces what `vigil monitor calibrate|eval` wrote before its logic moved here:
//! the golden files in `tests/fixtures/golden` (made by `capture.sh` with the previous binary on the
//! rollout fixtures). The scores that need the policy are checked by `crates/cli/tests/monitor_cli.rs`;
//! here every score that needs none, the tables, the cumulative plots and the VLM / Sentinel rows (the
//! VLM played in process by the rule of `scripted_vlm.py`).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use sha2::{Digest as _, Sha256};
use vigil_models::{
    FinishReason, VisionLanguageModel, VlmBackend, VlmConfig, VlmImage, VlmPart, VlmRequest,
    VlmResponse,
};
use vigil_monitor::eval::{
    EvalReport, Evaluator, Split, VlmAlarms, calibration_files, parse_pools,
};
use vigil_monitor::report::{markdown_table, summary_table, write_report};
use vigil_monitor::{
    Calibration, Frame, JointCalibration, QuantileRule, ScoreRegistry, VlmExamples,
    VlmMonitorConfig, VlmSetup,
};

const GOLDEN: &str = "tests/fixtures/golden";
const CRITERION: &str = "coverage >= 0.90 within 300 steps; positive = failed episode";
/// The scores that need no policy.
const SCORES: [&str; 6] = [
    "stac-mmd",
    "stac-fkl",
    "stac-rkl",
    "output-variance",
    "temporal-min",
    "elapsed-time",
];

fn rollouts(name: &str) -> PathBuf {
    PathBuf::from(format!("tests/fixtures/rollouts/{name}"))
}

fn golden(name: &str) -> String {
    std::fs::read_to_string(Path::new(GOLDEN).join(name)).unwrap()
}

fn splits() -> Vec<Split> {
    ["id", "ood"]
        .iter()
        .map(|n| Split::read(&rollouts(n)).unwrap())
        .collect()
}

#[test]
fn calibration_files_are_byte_identical() {
    let registry = ScoreRegistry::builtin();
    let split = Split::read(&rollouts("id")).unwrap();
    let successes: Vec<_> = split
        .episodes
        .iter()
        .filter(|e| e.success)
        .take(3)
        .collect();
    assert_eq!(successes.len(), 3);
    let dir = tempfile::tempdir().unwrap();
    for name in SCORES {
        // As capture.sh: `--model-samples 2` for every score.
        let config = vigil_monitor::ScoreConfig {
            model_samples: 2,
            ..registry.config(name).unwrap()
        };
        let scorer = registry.scorer(config, None).unwrap();
        let calibration = scorer
            .calibrate(&successes, 0.05, QuantileRule::Plain)
            .unwrap();
        let path = dir.path().join(format!("{name}.json"));
        calibration.save(&path).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            golden(&format!("cal/{name}.json")),
            "{name}"
        );
    }
}

/// The golden report's rows, summaries and table lines of `SCORES` only.
fn golden_subset() -> (serde_json::Value, Vec<String>) {
    let mut v: serde_json::Value = serde_json::from_str(&golden("eval.json")).unwrap();
    for key in ["results", "summary_over_pools"] {
        v[key]
            .as_array_mut()
            .unwrap()
            .retain(|r| SCORES.contains(&r["score"].as_str().unwrap()));
    }
    (v, score_lines(&golden("eval.txt")))
}

/// The table lines whose first cell is one of `SCORES`.
fn score_lines(text: &str) -> Vec<String> {
    text.lines()
        .filter(|l| {
            l.split(" | ")
                .next()
                .is_some_and(|cell| SCORES.contains(&cell.trim_start_matches("| ")))
        })
        .map(str::to_owned)
        .collect()
}

#[test]
fn evaluation_tables_and_plots_match_the_golden_ones() {
    let registry = ScoreRegistry::builtin();
    let splits = splits();
    let names: Vec<String> = splits.iter().map(|s| s.name.clone()).collect();
    let pools = parse_pools(&["both=id,ood".into(), "ood=ood".into()], &names).unwrap();
    let mut evaluator = Evaluator::new(&splits, pools, None).unwrap();
    let files = calibration_files(&[PathBuf::from(GOLDEN).join("cal")], &registry).unwrap();
    for file in files {
        let calibration = Calibration::load(&file).unwrap();
        if SCORES.contains(&calibration.score_name.as_str()) {
            let scorer = registry.from_calibration(&calibration, None).unwrap();
            evaluator.add_calibration(calibration, &scorer).unwrap();
        }
    }
    let evaluation = evaluator.finish(
        CRITERION.to_owned(),
        vec![rollouts("id"), rollouts("ood")],
        None,
    );
    let (want, want_lines) = golden_subset();
    let got = serde_json::to_string(&evaluation.report).unwrap();
    assert_eq!(got, want.to_string(), "eval --json, the same key order");
    let report = &evaluation.report;
    let text = format!(
        "{}\n{}",
        summary_table(&report.summary_over_pools),
        markdown_table(&report.results)
    );
    assert_eq!(score_lines(&text), want_lines);
    assert_eq!(
        want_lines.len(),
        SCORES.len() * (1 + 4),
        "a summary and 4 rows per score"
    );
    let dir = tempfile::tempdir().unwrap();
    write_report(dir.path(), &evaluation, &registry).unwrap();
    let sums = golden("report-png.sha256");
    for name in SCORES {
        let file = format!("cumulative-{name}.png");
        let digest = Sha256::digest(std::fs::read(dir.path().join(&file)).unwrap());
        let hex = digest.iter().fold(String::new(), |mut s, b| {
            let _ = write!(s, "{b:02x}");
            s
        });
        assert!(sums.contains(&format!("{hex}  {file}")), "{file}: {hex}");
    }
    let metrics: EvalReport =
        serde_json::from_slice(&std::fs::read(dir.path().join("metrics.json")).unwrap()).unwrap();
    assert_eq!(&metrics, report);
}

/// `scripted_vlm.py` in process: failure when the prompt's elapsed time is at least 15 s.
struct ScriptedVlm;

impl VisionLanguageModel for ScriptedVlm {
    fn name(&self) -> String {
        "openai:test-vlm".to_owned()
    }
    fn ask(&self, request: &VlmRequest) -> vigil_models::Result<VlmResponse> {
        let VlmPart::Text(text) = &request.parts[0] else {
            unreachable!("the prompt comes first")
        };
        let marker = "The current elapsed time is ";
        let at = text.find(marker).unwrap() + marker.len();
        let secs: f64 = text[at..].split(' ').next().unwrap().parse().unwrap();
        let verdict = if secs >= 15.0 { "failure" } else { "ok" };
        Ok(VlmResponse {
            text: format!("Analysis: scripted.\nOverall assessment: {verdict}"),
            finish_reason: FinishReason::Stop,
            output_tokens: None,
            attempts: 1,
            latency_secs: 0.0,
        })
    }
}

fn scripted_setup() -> VlmSetup {
    let backend = VlmConfig {
        base_url: Some("http://127.0.0.1:18765/v1".to_owned()),
        model: "test-vlm".to_owned(),
        ..VlmConfig::new(VlmBackend::OpenAi)
    };
    let monitor = VlmMonitorConfig {
        max_tokens: backend.max_tokens,
        temperature: backend.temperature,
        ..VlmMonitorConfig::default()
    };
    VlmSetup {
        model: Arc::new(ScriptedVlm),
        backend,
        monitor,
        examples: VlmExamples::default(),
        frame_px: 256,
    }
}

/// The recorded frames with a placeholder image: the scripted VLM reads only the prompt's time.
#[allow(clippy::unnecessary_wraps)] // the frame source `VlmSetup::replay` takes is fallible
fn frames(ep: &vigil_monitor::RolloutEpisode) -> anyhow::Result<Vec<Frame>> {
    let period = ep.control_period_secs;
    Ok((0..ep.steps())
        .map(|t| Frame {
            inference_step: t,
            env_step: ep.env_steps[t],
            elapsed_secs: ep.env_steps[t] as f64 * period,
            image: VlmImage::png(vec![0x89, b'P', b'N', b'G']),
        })
        .collect())
}

#[test]
fn vlm_sentinel_and_joint_rows_match_the_golden_ones() {
    let registry = ScoreRegistry::builtin();
    let vlm = scripted_setup();
    let splits = splits();
    let names: Vec<String> = splits.iter().map(|s| s.name.clone()).collect();
    let alarms = VlmAlarms {
        row_name: vlm.row_name(),
        alarms: splits
            .iter()
            .map(|s| {
                vlm.replay(&s.name, &s.refs(), frames, || {})
                    .unwrap()
                    .alarms
            })
            .collect(),
    };
    let mut evaluator =
        Evaluator::new(&splits, parse_pools(&[], &names).unwrap(), Some(alarms)).unwrap();
    let files = calibration_files(
        &[
            PathBuf::from(GOLDEN).join("joint/stac-mmd.json"),
            PathBuf::from(GOLDEN).join("cal/temporal-min.json"),
        ],
        &registry,
    )
    .unwrap();
    for file in files {
        let calibration = Calibration::load(&file).unwrap();
        let scorer = registry.from_calibration(&calibration, None).unwrap();
        evaluator.add_calibration(calibration, &scorer).unwrap();
    }
    let joint =
        JointCalibration::load(&PathBuf::from(GOLDEN).join("joint/joint-stac-mmd.json")).unwrap();
    evaluator.add_joint(&joint).unwrap();
    let evaluation = evaluator.finish(
        CRITERION.to_owned(),
        vec![rollouts("id"), rollouts("ood")],
        Some(vlm.describe()),
    );
    let got = serde_json::to_string(&evaluation.report).unwrap() + "\n";
    assert_eq!(got, golden("eval-vlm.json"));

    // The joint calibration of the golden run, from the replay of the calibration successes.
    let id = &splits[0];
    let successes: Vec<_> = id.episodes.iter().filter(|e| e.success).take(3).collect();
    let replay = vlm
        .replay("calibration", &successes, frames, || {})
        .unwrap();
    let again = vlm
        .calibrate_joint(&joint.stac, &replay, joint.delta)
        .unwrap();
    assert_eq!(again, joint);
    assert_eq!(again.vlm_flagged, [true, false, false]);
}
