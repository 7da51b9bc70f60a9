//! The diffusion policy both ways with LeRobot 0.4.4, without Python: the tensor-name map against
//! LeRobot's own names, export -> import round trips, a policy made by LeRobot itself imported and
//! predicting what LeRobot predicted for it, and the errors of bad folders.
//!
//! Fixtures (`tests/fixtures/lerobot-0.4.4/`, written by `scripts/interop/lerobot_policy.py
//! --fixtures-only` with lerobot 0.4.4): `pusht-dp-tensors.txt` (LeRobot's names and shapes for a
//! policy shaped like `models/pusht-dp`), `tiny-diffusion/` (a random-init LeRobot policy saved with
//! `save_pretrained`) and `tiny-diffusion-expected.json` (LeRobot's predictions for a fixed noise).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use serde_json::Value;
use vigil_nn::params::{read_safetensors, write_safetensors};
use vigil_nn::scheduler::Sampler;
use vigil_policy::PolicyError;
use vigil_policy::diffusion::DiffusionPolicy;
use vigil_policy::lerobot::{
    self, CONFIG_FILE, MODEL_FILE, ObsSplit, POSTPROCESSOR_FILE, PREPROCESSOR_FILE, PredictRequest,
    export_lerobot, from_lerobot_name, import_lerobot, to_lerobot_name,
};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/lerobot-0.4.4")
}

fn shipped() -> DiffusionPolicy {
    DiffusionPolicy::load(&repo().join("models/pusht-dp")).unwrap()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn lerobot_names() -> BTreeMap<String, Vec<usize>> {
    std::fs::read_to_string(fixtures().join("pusht-dp-tensors.txt"))
        .unwrap()
        .lines()
        .map(|l| {
            let (name, shape) = l.split_once(' ').unwrap();
            let shape: Vec<usize> = serde_json::from_str(shape).unwrap();
            (name.to_string(), shape)
        })
        .collect()
}

#[test]
fn the_name_map_covers_all_148_tensors_exactly_once() {
    let policy = shipped();
    let theirs = lerobot_names();
    assert_eq!(theirs.len(), 148);
    let mut seen = BTreeSet::new();
    let mut same = 0;
    for p in policy.params().params() {
        let lr = to_lerobot_name(&p.name);
        assert_eq!(theirs.get(&lr), Some(&p.torch_shape), "{} -> {lr}", p.name);
        assert!(seen.insert(lr.clone()), "{lr} mapped twice");
        assert_eq!(from_lerobot_name(&lr).as_deref(), Some(p.name.as_str()));
        same += usize::from(lr.strip_prefix(lerobot::TENSOR_PREFIX) == Some(p.name.as_str()));
    }
    assert_eq!(seen.len(), theirs.len());
    assert_eq!(same, 44, "names already equal on both sides");
    assert_eq!(
        to_lerobot_name("down_modules.0.0.blocks.1.block.0.weight"),
        "diffusion.unet.down_modules.0.0.conv2.block.0.weight"
    );
    assert_eq!(
        to_lerobot_name("up_modules.1.2.conv.bias"),
        "diffusion.unet.up_modules.1.2.bias"
    );
    assert_eq!(from_lerobot_name("diffusion.rgb_encoder.out.weight"), None);
}

fn exported(dir: &Path) -> DiffusionPolicy {
    let policy = shipped();
    export_lerobot(&policy, &ObsSplit::pusht_keypoints(), dir).unwrap();
    policy
}

fn keys(v: &Value) -> Vec<String> {
    v.as_object().unwrap().keys().cloned().collect()
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// JSON keys in file order (serde_json's `Value` sorts them).
fn ordered_keys(path: &Path) -> Vec<String> {
    let c: lerobot::LeRobotDiffusionConfig =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let v = serde_json::to_string(&c).unwrap();
    let text = std::fs::read_to_string(path).unwrap();
    let order = |t: &str| -> Vec<String> {
        let top: Value = serde_json::from_str(t).unwrap();
        let mut k = keys(&top);
        k.sort_by_key(|k| t.find(&format!("\"{k}\"")).unwrap());
        k
    };
    assert_eq!(order(&v), order(&text), "re-serialised order");
    order(&text)
}

#[test]
fn export_writes_the_files_lerobot_writes_with_its_fields() {
    let dir = tempfile::tempdir().unwrap();
    exported(dir.path());
    let ours: BTreeSet<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    let theirs: BTreeSet<String> = std::fs::read_dir(fixtures().join("tiny-diffusion"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(ours, theirs);
    // config.json: LeRobot's fields in LeRobot's order.
    assert_eq!(
        ordered_keys(&dir.path().join(CONFIG_FILE)),
        ordered_keys(&fixtures().join("tiny-diffusion").join(CONFIG_FILE))
    );
    let c = json(&dir.path().join(CONFIG_FILE));
    assert_eq!(c["type"], "diffusion");
    assert_eq!(c["noise_scheduler_type"], "DDIM");
    assert_eq!(c["num_inference_steps"], 10);
    assert_eq!(c["input_features"]["observation.state"]["shape"][0], 2);
    assert_eq!(
        c["input_features"]["observation.environment_state"]["shape"][0],
        18
    );
    assert_eq!(c["normalization_mapping"]["ENV"], "MIN_MAX");
    // The pipelines: the same steps as LeRobot's, with the same state files.
    for file in [PREPROCESSOR_FILE, POSTPROCESSOR_FILE] {
        let (a, b) = (
            json(&dir.path().join(file)),
            json(&fixtures().join("tiny-diffusion").join(file)),
        );
        assert_eq!(a["name"], b["name"]);
        let steps = |v: &Value| -> Vec<(Value, Value, Vec<String>)> {
            v["steps"]
                .as_array()
                .unwrap()
                .iter()
                .map(|s| {
                    (
                        s["registry_name"].clone(),
                        s["state_file"].clone(),
                        keys(&s["config"]),
                    )
                })
                .collect()
        };
        assert_eq!(steps(&a), steps(&b), "{file}");
    }
    // Statistics files: the same tensor names as LeRobot's.
    for file in [
        lerobot::PREPROCESSOR_STATE_FILE,
        lerobot::POSTPROCESSOR_STATE_FILE,
    ] {
        let (a, _) = read_safetensors(&dir.path().join(file)).unwrap();
        let (b, _) = read_safetensors(&fixtures().join("tiny-diffusion").join(file)).unwrap();
        let a: BTreeSet<_> = a.keys().collect();
        let mm: BTreeSet<_> = b
            .keys()
            .filter(|k| matches!(k.rsplit_once('.'), Some((_, "min" | "max"))))
            .collect();
        assert_eq!(a, mm, "{file}");
    }
    // The weights: LeRobot's names and shapes.
    let (w, _) = read_safetensors(&dir.path().join(MODEL_FILE)).unwrap();
    let w: BTreeMap<String, Vec<usize>> = w.into_iter().map(|(k, (s, _))| (k, s)).collect();
    assert_eq!(w, lerobot_names());
}

#[test]
fn exported_stats_normalise_as_vigil_does() {
    let dir = tempfile::tempdir().unwrap();
    let policy = exported(dir.path());
    let (stats, _) = read_safetensors(&dir.path().join(lerobot::PREPROCESSOR_STATE_FILE)).unwrap();
    let get = |k: &str| stats[k].1.clone();
    let (smin, smax) = (get("observation.state.min"), get("observation.state.max"));
    let (emin, emax) = (
        get("observation.environment_state.min"),
        get("observation.environment_state.max"),
    );
    let n = &policy.config().obs_normalizer;
    let x: Vec<f32> = (0..20).map(|i| 100.0 + 13.0 * i as f32).collect();
    let mut ours = x.clone();
    n.normalize(&mut ours);
    // LeRobot's MIN_MAX: 2 (x - min) / (max - min) - 1.
    let lerobot = |v: f32, lo: f32, hi: f32| 2.0 * (v - lo) / (hi - lo) - 1.0;
    for d in 0..18 {
        let l = lerobot(x[d], emin[d], emax[d]);
        assert!((l - ours[d]).abs() < 1e-5, "env {d}: {l} vs {}", ours[d]);
    }
    for d in 0..2 {
        let l = lerobot(x[18 + d], smin[d], smax[d]);
        assert!(
            (l - ours[18 + d]).abs() < 1e-5,
            "state {d}: {l} vs {}",
            ours[18 + d]
        );
    }
}

#[test]
fn exported_film_weights_take_lerobots_state_then_env_columns() {
    let dir = tempfile::tempdir().unwrap();
    let policy = exported(dir.path());
    let (w, _) = read_safetensors(&dir.path().join(MODEL_FILE)).unwrap();
    let name = "mid_modules.0.cond_encoder.1.weight";
    let i = policy
        .params()
        .params()
        .iter()
        .position(|p| p.name == name)
        .unwrap();
    let ours = policy.params().torch_values(i);
    let (shape, theirs) = &w[&to_lerobot_name(name)];
    let cols = shape[1];
    assert_eq!(cols, 128 + 40);
    for row in [0, 7, shape[0] - 1] {
        let o = &ours[row * cols..(row + 1) * cols];
        let t = &theirs[row * cols..(row + 1) * cols];
        assert_eq!(o[..128], t[..128], "step-embedding columns stay");
        for step in 0..2 {
            let (vo, lo) = (128 + 20 * step, 128 + 20 * step);
            // LeRobot [state x, state y, env 0..18] = vigil [18, 19, 0..18] at each step.
            assert_eq!(t[lo], o[vo + 18]);
            assert_eq!(t[lo + 1], o[vo + 19]);
            assert_eq!(t[lo + 2..lo + 20], o[vo..vo + 18]);
        }
    }
}

#[test]
fn export_then_import_gives_back_the_tensors_and_the_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let policy = exported(dir.path());
    let (back, summary) = import_lerobot(dir.path()).unwrap();
    assert_eq!(summary.obs_key, "observation.keypoints");
    assert_eq!(summary.tensors, 148);
    assert_eq!(summary.sampler, "ddim-10");
    let (a, b) = (
        policy.params().torch_tensors(""),
        back.params().torch_tensors(""),
    );
    assert_eq!(a.len(), b.len());
    for ((na, sa, va), (nb, sb, vb)) in a.iter().zip(&b) {
        assert_eq!((na, sa), (nb, sb));
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(va), bits(vb), "{na} is not byte-identical");
    }
    // Everything but the normalisers (min / max in f32 in between) is equal.
    let (ca, cb) = (policy.config(), back.config());
    let mut cb2 = cb.clone();
    cb2.obs_normalizer = ca.obs_normalizer.clone();
    cb2.action_normalizer = ca.action_normalizer.clone();
    assert_eq!(ca, &cb2);
    for (x, y) in [
        (&ca.obs_normalizer, &cb.obs_normalizer),
        (&ca.action_normalizer, &cb.action_normalizer),
    ] {
        for d in 0..x.dim() {
            assert!((x.scale[d] - y.scale[d]).abs() <= 1e-6 * x.scale[d].abs());
            assert!((x.offset[d] - y.offset[d]).abs() <= 1e-5);
        }
    }
    // The same chunk from the same noise.
    let obs: Vec<f32> = (0..40).map(|i| 150.0 + 5.0 * i as f32).collect();
    let mut rng = vigil_core::rng::seeded(3);
    let noise: Vec<f32> = (0..4 * 16 * 2)
        .map(|_| rand_distr::Distribution::sample(&rand_distr::StandardNormal, &mut rng))
        .collect();
    let s = Sampler::Ddim { steps: 10 };
    let mut r = vigil_core::rng::seeded(0);
    let xa = policy
        .denoise_from_noise(&obs, &noise, 4, s, &mut r)
        .unwrap();
    let xb = back.denoise_from_noise(&obs, &noise, 4, s, &mut r).unwrap();
    let d = max_abs_diff(&xa, &xb);
    assert!(d < 1e-4, "normalised chunk differs by {d}");
    // And the imported directory is a vigil policy directory.
    let out = tempfile::tempdir().unwrap();
    lerobot::import_lerobot_to(dir.path(), out.path()).unwrap();
    let loaded = DiffusionPolicy::load(out.path()).unwrap();
    assert_eq!(loaded.config(), back.config());
}

#[test]
fn a_policy_made_by_lerobot_predicts_what_lerobot_predicted() {
    let (policy, summary) = import_lerobot(&fixtures().join("tiny-diffusion")).unwrap();
    assert_eq!(summary.obs_key, "observation.keypoints");
    assert_eq!(
        summary.normalization,
        vec![
            ("observation.state".to_string(), "MEAN_STD".to_string()),
            (
                "observation.environment_state".to_string(),
                "IDENTITY".to_string()
            ),
            ("action".to_string(), "MIN_MAX".to_string()),
        ]
    );
    let e = json(&fixtures().join("tiny-diffusion-expected.json"));
    let floats = |v: &Value| -> Vec<f32> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect()
    };
    let request = PredictRequest {
        obs_window: floats(&e["obs_window"]),
        batch: e["batch"].as_u64().unwrap() as usize,
        noise: floats(&e["noise"]),
        timesteps: vec![90, 50, 0],
        sampler: None,
    };
    let r = lerobot::predict(&policy, &request).unwrap();
    // vigil's cond is [keypoints (18), agent (2)] per step; LeRobot's [state (2), env (18)].
    let lr_cond = floats(&e["lerobot_cond"]);
    let ours: Vec<f32> = r
        .cond
        .chunks(20)
        .flat_map(|s| s[18..].iter().chain(&s[..18]).copied().collect::<Vec<_>>())
        .collect();
    assert!(max_abs_diff(&ours, &lr_cond) < 1e-4);
    for p in &r.eps {
        let d = max_abs_diff(&p.eps, &floats(&e["lerobot_eps"][p.t.to_string()]));
        assert!(d < 1e-4, "eps at t = {}: {d}", p.t);
    }
    let d = max_abs_diff(&r.chunk_normalized, &floats(&e["lerobot_chunk_normalized"]));
    assert!(d < 1e-4, "denoised chunk: {d}");
    // The executed actions in raw units (pixels): chunk[1..9].
    let exec: Vec<f32> = r.chunk.chunks(32).flat_map(|c| c[2..18].to_vec()).collect();
    let theirs = floats(&e["lerobot_executed"]);
    let scale = theirs.iter().fold(0f32, |m, x| m.max(x.abs()));
    let d = max_abs_diff(&exec, &theirs);
    assert!(
        d < 1e-4 * scale.max(1.0),
        "executed actions: {d} (scale {scale})"
    );
}

// ---------------------------------------------------------------------------------------------
// Bad folders

fn tiny_copy() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for e in std::fs::read_dir(fixtures().join("tiny-diffusion")).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dir.path().join(e.file_name())).unwrap();
    }
    dir
}

fn edit_config(dir: &Path, edit: impl FnOnce(&mut serde_json::Map<String, Value>)) {
    let path = dir.join(CONFIG_FILE);
    let mut v = json(&path);
    edit(v.as_object_mut().unwrap());
    std::fs::write(path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

fn edit_weights(dir: &Path, edit: impl FnOnce(&mut HashMap<String, (Vec<usize>, Vec<f32>)>)) {
    let path = dir.join(MODEL_FILE);
    let (mut t, _) = read_safetensors(&path).unwrap();
    edit(&mut t);
    let list: Vec<_> = t.into_iter().map(|(k, (s, v))| (k, s, v)).collect();
    write_safetensors(&path, &list, None).unwrap();
}

fn import_err(dir: &Path) -> (PolicyError, String) {
    let err = import_lerobot(dir).unwrap_err();
    let text = vigil_core::ErrorChain(&err).to_string();
    (err, text)
}

#[test]
fn other_policy_types_are_refused_naming_the_field() {
    let dir = tiny_copy();
    edit_config(dir.path(), |c| {
        c.insert("type".into(), "act".into());
    });
    let (err, text) = import_err(dir.path());
    assert!(
        matches!(err, PolicyError::LeRobotField { ref field, .. } if field == "type"),
        "{text}"
    );
    assert!(
        text.contains("config.json") && text.contains("\"act\""),
        "{text}"
    );
}

#[test]
fn image_policies_are_refused_naming_the_feature() {
    let dir = tiny_copy();
    edit_config(dir.path(), |c| {
        c["input_features"].as_object_mut().unwrap().insert(
            "observation.image".into(),
            serde_json::json!({"type": "VISUAL", "shape": [3, 96, 96]}),
        );
    });
    let (_, text) = import_err(dir.path());
    assert!(
        text.contains("input_features.observation.image") && text.contains("image-based"),
        "{text}"
    );
    // Image-encoder tensors alone are refused too.
    let dir = tiny_copy();
    edit_weights(dir.path(), |t| {
        t.insert(
            "diffusion.rgb_encoder.out.weight".into(),
            (vec![2, 2], vec![0.0; 4]),
        );
    });
    let (_, text) = import_err(dir.path());
    assert!(text.contains("diffusion.rgb_encoder.out.weight"), "{text}");
}

#[test]
fn unsupported_sampler_settings_are_refused_naming_the_field() {
    for (field, value) in [
        ("prediction_type", Value::from("sample")),
        ("clip_sample_range", Value::from(2.5)),
        ("noise_scheduler_type", Value::from("DPM")),
        ("beta_schedule", Value::from("scaled_linear")),
    ] {
        let dir = tiny_copy();
        edit_config(dir.path(), |c| {
            c.insert(field.into(), value.clone());
        });
        let (err, text) = import_err(dir.path());
        assert!(
            matches!(err, PolicyError::LeRobotField { field: ref f, .. } if f == field),
            "{field}: {text}"
        );
        assert!(
            text.contains(&value.to_string().trim_matches('"').to_string()),
            "{text}"
        );
    }
    let dir = tiny_copy();
    edit_config(dir.path(), |c| {
        c.insert("noise_scheduler_type".into(), "DDPM".into());
    });
    let (_, text) = import_err(dir.path());
    assert!(text.contains("num_inference_steps = 10"), "{text}");
}

#[test]
fn missing_unexpected_and_misshapen_tensors_are_named() {
    let name = "diffusion.unet.mid_modules.1.conv2.block.1.weight";
    let dir = tiny_copy();
    edit_weights(dir.path(), |t| {
        t.remove(name);
    });
    let (err, text) = import_err(dir.path());
    assert!(matches!(err, PolicyError::LeRobotTensor { .. }), "{text}");
    assert!(text.contains(name) && text.contains("missing"), "{text}");

    let dir = tiny_copy();
    edit_weights(dir.path(), |t| {
        t.get_mut(name).unwrap().0 = vec![4, 4];
    });
    let (_, text) = import_err(dir.path());
    assert!(text.contains(name) && text.contains("[4, 4]"), "{text}");

    // A second spelling of a tensor (vigil's own name under LeRobot's prefix) is not taken for it.
    let dir = tiny_copy();
    edit_weights(dir.path(), |t| {
        let v = t[name].clone();
        t.insert(
            "diffusion.unet.mid_modules.1.blocks.1.block.1.weight".into(),
            v,
        );
    });
    let (_, text) = import_err(dir.path());
    assert!(
        text.contains("mid_modules.1.blocks.1.block.1.weight") && text.contains("unexpected"),
        "{text}"
    );

    // The config's sizes must match the weights.
    let dir = tiny_copy();
    edit_config(dir.path(), |c| {
        c.insert("down_dims".into(), serde_json::json!([8, 24]));
    });
    let (_, text) = import_err(dir.path());
    assert!(
        text.contains("model.safetensors") && text.contains("expected [24"),
        "{text}"
    );
}

#[test]
fn broken_or_pre_0_4_folders_are_errors_not_panics() {
    // No processors: a LeRobot < 0.4 folder.
    let dir = tiny_copy();
    std::fs::remove_file(dir.path().join(PREPROCESSOR_FILE)).unwrap();
    let (_, text) = import_err(dir.path());
    assert!(
        text.contains("policy_preprocessor.json") && text.contains("migrate_policy_normalization"),
        "{text}"
    );
    // Truncated weights.
    let dir = tiny_copy();
    let w = std::fs::read(dir.path().join(MODEL_FILE)).unwrap();
    std::fs::write(dir.path().join(MODEL_FILE), &w[..w.len() / 2]).unwrap();
    let (_, text) = import_err(dir.path());
    assert!(text.contains("model.safetensors"), "{text}");
    // Garbage config.
    let dir = tiny_copy();
    std::fs::write(
        dir.path().join(CONFIG_FILE),
        "{\"type\": \"diffusion\", \"horizon\": \"x\"}",
    )
    .unwrap();
    let (_, text) = import_err(dir.path());
    assert!(
        text.contains("config.json: horizon = \"x\"") && text.contains("invalid type"),
        "{text}"
    );
    // Statistics without what the mode needs.
    let dir = tiny_copy();
    let path = dir.path().join(lerobot::POSTPROCESSOR_STATE_FILE);
    let (mut t, _) = read_safetensors(&path).unwrap();
    t.remove("action.min");
    let list: Vec<_> = t.into_iter().map(|(k, (s, v))| (k, s, v)).collect();
    write_safetensors(&path, &list, None).unwrap();
    let (_, text) = import_err(dir.path());
    assert!(
        text.contains("action.min") && text.contains("MIN_MAX"),
        "{text}"
    );
    // An unknown processor step.
    let dir = tiny_copy();
    let path = dir.path().join(PREPROCESSOR_FILE);
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace("to_batch_processor", "my_custom_step");
    std::fs::write(&path, text).unwrap();
    let (_, text) = import_err(dir.path());
    assert!(
        text.contains("steps[1].registry_name") && text.contains("my_custom_step"),
        "{text}"
    );
}

#[test]
fn observation_splits_are_checked() {
    assert!(ObsSplit::new(20, vec![18, 19]).is_ok());
    for state in [vec![], vec![20], vec![3, 3], (0..20).collect()] {
        let err = ObsSplit::new(20, state.clone()).unwrap_err().to_string();
        assert!(err.contains(&format!("{state:?}")), "{err}");
    }
    let split = ObsSplit::new(5, vec![4, 1]).unwrap();
    assert_eq!(split.env(), vec![0, 2, 3]);
    assert_eq!(split.lerobot_order(), vec![4, 1, 0, 2, 3]);
    // A split of the wrong size is refused on export.
    let dir = tempfile::tempdir().unwrap();
    let err = export_lerobot(&shipped(), &split, dir.path())
        .unwrap_err()
        .to_string();
    assert!(err.contains("20 dimensions"), "{err}");
}

#[test]
fn writing_over_a_folder_replaces_the_policy_files_only_and_leaves_no_staging() {
    let dir = tempfile::tempdir().unwrap();
    // A stale staging directory of an interrupted run and a file of the user's.
    std::fs::create_dir_all(dir.path().join(".vigil-staging")).unwrap();
    std::fs::write(dir.path().join(".vigil-staging/model.safetensors"), b"half").unwrap();
    std::fs::write(dir.path().join("README.md"), b"mine").unwrap();
    std::fs::write(dir.path().join(CONFIG_FILE), b"{\"old\": true}").unwrap();
    exported(dir.path());
    assert!(!dir.path().join(".vigil-staging").exists());
    assert_eq!(
        std::fs::read(dir.path().join("README.md")).unwrap(),
        b"mine"
    );
    assert_eq!(json(&dir.path().join(CONFIG_FILE))["type"], "diffusion");
    import_lerobot(dir.path()).unwrap();
    // Import into a directory: policy.json and model.safetensors, nothing else.
    let out = tempfile::tempdir().unwrap();
    lerobot::import_lerobot_to(dir.path(), out.path()).unwrap();
    let names: BTreeSet<String> = std::fs::read_dir(out.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        BTreeSet::from(["model.safetensors".to_string(), "policy.json".to_string()])
    );
    // A refused import writes nothing.
    let bad = tiny_copy();
    edit_config(bad.path(), |c| {
        c.insert("type".into(), "act".into());
    });
    let out = tempfile::tempdir().unwrap();
    assert!(lerobot::import_lerobot_to(bad.path(), out.path()).is_err());
    assert_eq!(std::fs::read_dir(out.path()).unwrap().count(), 0);
}
