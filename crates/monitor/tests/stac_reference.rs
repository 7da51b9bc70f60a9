//! Agreement with the independent NumPy/SciPy implementation (scripts/monitor/stac_reference.py), on the
//! committed fixture `tests/fixtures/stac_reference.json` (regenerate with
//! `--make-fixture crates/monitor/tests/fixtures/stac_reference.json`).

use serde_json::Value;
use vigil_monitor::{KdeBandwidth, MmdBandwidth, StacConfig, StacScorer, Statistic};

fn statistic(label: &str, fixed_gamma: f64, fixed_sigma: f64) -> Statistic {
    match label.split_once('/').expect("name/bandwidth") {
        ("stac-mmd", "median") => Statistic::Mmd {
            bandwidth: MmdBandwidth::Median,
        },
        ("stac-mmd", "max-eig") => Statistic::Mmd {
            bandwidth: MmdBandwidth::MaxEig,
        },
        ("stac-mmd", _) => Statistic::Mmd {
            bandwidth: MmdBandwidth::Fixed(fixed_gamma),
        },
        (name, bw) => {
            let bandwidth = if bw == "max-eig" {
                KdeBandwidth::MaxEig
            } else {
                KdeBandwidth::Fixed(fixed_sigma)
            };
            match name {
                "stac-fkl" => Statistic::ForwardKl { bandwidth },
                "stac-rkl" => Statistic::ReverseKl { bandwidth },
                other => panic!("unknown statistic {other}"),
            }
        }
    }
}

fn f32s(v: &Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

fn close(got: f64, want: f64) -> bool {
    (got - want).abs() <= 1e-6 * want.abs() + 1e-12
}

#[test]
fn matches_numpy_reference() -> anyhow::Result<()> {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/stac_reference.json"
    ))?;
    let doc: Value = serde_json::from_str(&text)?;
    let fixed_gamma = doc["fixed_gamma"].as_f64().unwrap();
    let fixed_sigma = doc["fixed_sigma"].as_f64().unwrap();
    let mut checked = 0;
    for case in doc["cases"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let usize_of = |k: &str| case[k].as_u64().unwrap() as usize;
        let dims: Option<Vec<usize>> = serde_json::from_value(case["dims"].clone())?;
        let (prev, curr) = (f32s(&case["prev"]), f32s(&case["curr"]));
        let (nb_prev, nb_curr) = (usize_of("prev_batch"), usize_of("curr_batch"));
        for (label, want) in case["values"].as_object().unwrap() {
            let want = want.as_f64().unwrap();
            let statistic = statistic(label, fixed_gamma, fixed_sigma);
            let config = StacConfig {
                horizon: usize_of("horizon"),
                execution_horizon: usize_of("execution_horizon"),
                action_dim: usize_of("action_dim"),
                dims: dims.clone(),
                statistic,
            };
            let mut scorer = StacScorer::new(config)?;
            let got = scorer.distance(&prev, nb_prev, &curr, nb_curr)?;
            assert!(
                close(got, want),
                "{name} {label}: rust {got:.17e} numpy {want:.17e}"
            );
            let bw = scorer.last_bandwidth().unwrap();
            match label.as_str() {
                "stac-mmd/median" => {
                    let g = case["median_gamma"].as_f64().unwrap();
                    assert!(close(bw, g), "{name}: median gamma {bw} vs {g}");
                }
                "stac-mmd/max-eig" => {
                    let l = case["lambda_max"].as_f64().unwrap();
                    assert!(close(1.0 / bw, l), "{name}: lambda_max {} vs {l}", 1.0 / bw);
                }
                _ => {}
            }
            checked += 1;
        }
    }
    assert_eq!(checked, 14);
    Ok(())
}
