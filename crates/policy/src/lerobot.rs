//! LeRobot interop for the diffusion policy, both ways: [`export_lerobot`] writes a vigil policy as the
//! `pretrained_model` folder LeRobot 0.4.4 saves for its `DiffusionPolicy`, and [`import_lerobot`]
//! turns a state-based LeRobot diffusion policy folder into a vigil policy.
//!
//! ## The folder (LeRobot 0.4.4)
//! | file | what |
//! | --- | --- |
//! | `config.json` | `DiffusionConfig` with `"type": "diffusion"` ([`LeRobotDiffusionConfig`]) |
//! | `model.safetensors` | the 148 U-Net tensors, LeRobot's names (`diffusion.unet.` + [`to_lerobot_name`]) |
//! | `policy_preprocessor.json` | rename, to-batch, device, `normalizer_processor` steps |
//! | `policy_preprocessor_step_3_normalizer_processor.safetensors` | `{feature}.min` / `{feature}.max` |
//! | `policy_postprocessor.json` | `unnormalizer_processor`, device steps |
//! | `policy_postprocessor_step_0_unnormalizer_processor.safetensors` | the same statistics |
//!
//! ## The mapping
//! - Names: vigil follows the reference diffusion policy's module tree; LeRobot's
//!   `DiffusionConditionalUnet1d` names a residual block's convolutions `conv1` / `conv2` (vigil:
//!   `blocks.0` / `blocks.1`) and its down / up sampling convolutions `down_modules.i.2` (vigil:
//!   `down_modules.i.2.conv`); everything else (`diffusion_step_encoder`, `cond_encoder.1`,
//!   `residual_conv`, `final_conv`) is the same. LeRobot's tensors carry the prefix `diffusion.unet.`.
//!   Layouts are PyTorch's on both sides, so values are copied bit for bit.
//! - Observations: LeRobot conditions on `observation.state` and `observation.environment_state`
//!   (or images), concatenated per step as `[state, env_state]` and flattened over `n_obs_steps`.
//!   A vigil observation is one vector; an [`ObsSplit`] says which of its dimensions are LeRobot's
//!   state (the rest, in order, are its environment state). For PushT's `observation.keypoints`
//!   (9 block keypoints x, y, then the agent's x, y) the state is the agent (dimensions 18, 19) and
//!   the environment state the 18 keypoint values. The global-conditioning input columns of every
//!   FiLM `cond_encoder.1.weight` are permuted accordingly (the step-embedding columns stay first).
//! - Normalisation: vigil's `x * scale + offset` is LeRobot's `MIN_MAX` `2 (x - min) / (max - min) - 1`
//!   with `min = (-1 - offset) / scale`, `max = (1 - offset) / scale`. Importing also takes `MEAN_STD`,
//!   `QUANTILES`, `QUANTILE10` and `IDENTITY` (all affine).
//! - Sampler: DDIM with `num_inference_steps` steps (or DDPM over every training step), `epsilon`
//!   prediction, clipping to `[-1, 1]`.
//!
//! Not supported (refused with the file, field and value): image observations, other policy types,
//! `sample` prediction, a clipping range other than 1, strided DDPM, beta schedules other than
//! `squaredcos_cap_v2` and `linear`, pre-0.4 folders (normalisation buffers in the weights).

use std::collections::{BTreeSet, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};

use serde::de::{MapAccess, Visitor};
use serde::ser::SerializeMap;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use serde_json::Value;
use vigil_data::columns;
use vigil_nn::normalizer::RangeNormalizer;
use vigil_nn::params::{ParamSet, read_safetensors, write_safetensors};
use vigil_nn::scheduler::{BetaSchedule, Sampler, ScheduleConfig};
use vigil_nn::unet::{ConditionalUnet1D, UnetConfig};

use crate::PolicyError;
use crate::diffusion::{
    CONFIG_FILE as POLICY_CONFIG_FILE, DiffusionPolicy, DiffusionPolicyConfig, WEIGHTS_FILE,
    save_policy,
};

/// The LeRobot release whose layout is written and read.
pub const LEROBOT_VERSION: &str = "0.4.4";
/// The policy config.
pub const CONFIG_FILE: &str = "config.json";
/// The policy weights.
pub const MODEL_FILE: &str = "model.safetensors";
/// The pre-processing pipeline.
pub const PREPROCESSOR_FILE: &str = "policy_preprocessor.json";
/// The post-processing pipeline.
pub const POSTPROCESSOR_FILE: &str = "policy_postprocessor.json";
/// The normaliser statistics of the pre-processor (written by [`export_lerobot`]).
pub const PREPROCESSOR_STATE_FILE: &str =
    "policy_preprocessor_step_3_normalizer_processor.safetensors";
/// The normaliser statistics of the post-processor (written by [`export_lerobot`]).
pub const POSTPROCESSOR_STATE_FILE: &str =
    "policy_postprocessor_step_0_unnormalizer_processor.safetensors";
/// LeRobot's robot-state feature.
pub const OBS_STATE: &str = "observation.state";
/// LeRobot's environment-state feature.
pub const OBS_ENV_STATE: &str = "observation.environment_state";
/// LeRobot's action feature.
pub const ACTION: &str = "action";
/// The observation key of an imported policy whose features are not PushT's keypoints: the
/// per-step concatenation `[observation.state, observation.environment_state]`.
pub const CONCAT_OBS_KEY: &str = "observation.state+observation.environment_state";
/// The prefix of the U-Net's tensors in LeRobot's `model.safetensors`.
pub const TENSOR_PREFIX: &str = "diffusion.unet.";

const NORMALIZER_STEP: &str = "normalizer_processor";
const UNNORMALIZER_STEP: &str = "unnormalizer_processor";
const DEFAULT_EPS: f64 = 1e-8;

/// The LeRobot name of a vigil U-Net tensor (`down_modules.0.0.blocks.1.block.0.weight` ->
/// `diffusion.unet.down_modules.0.0.conv2.block.0.weight`).
pub fn to_lerobot_name(name: &str) -> String {
    let parts: Vec<&str> = name.split('.').collect();
    let mut out: Vec<&str> = Vec::with_capacity(parts.len());
    let mut i = 0;
    while i < parts.len() {
        let p = parts[i];
        // A residual block's convolution blocks.
        if p == "blocks" && i + 1 < parts.len() && matches!(parts[i + 1], "0" | "1") {
            out.push(if parts[i + 1] == "0" {
                "conv1"
            } else {
                "conv2"
            });
            i += 2;
            continue;
        }
        // `down_modules.i.2.conv` / `up_modules.j.2.conv`: the sampling convolution itself.
        if p == "conv"
            && i == 3
            && parts[2] == "2"
            && matches!(parts[0], "down_modules" | "up_modules")
        {
            i += 1;
            continue;
        }
        out.push(p);
        i += 1;
    }
    format!("{TENSOR_PREFIX}{}", out.join("."))
}

/// The vigil name of a LeRobot U-Net tensor, or `None` for a name outside `diffusion.unet.`.
pub fn from_lerobot_name(name: &str) -> Option<String> {
    let rest = name.strip_prefix(TENSOR_PREFIX)?;
    let parts: Vec<&str> = rest.split('.').collect();
    let mut out: Vec<&str> = Vec::with_capacity(parts.len() + 1);
    for (i, &p) in parts.iter().enumerate() {
        match p {
            "conv1" => out.extend(["blocks", "0"]),
            "conv2" => out.extend(["blocks", "1"]),
            _ => {
                out.push(p);
                if i == 2
                    && p == "2"
                    && matches!(parts[0], "down_modules" | "up_modules")
                    && parts.len() == 4
                {
                    out.push("conv");
                }
            }
        }
    }
    Some(out.join("."))
}

/// Which dimensions of a vigil observation vector LeRobot sees as `observation.state`; the others,
/// in order, are `observation.environment_state`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ObsSplit {
    obs_dim: usize,
    state: Vec<usize>,
}

impl ObsSplit {
    /// A split of an `obs_dim`-vector with the given state dimensions (in LeRobot's order).
    ///
    /// # Errors
    /// [`PolicyError::ObsSplit`] if a dimension is out of range or repeated, or if either part
    /// would be empty (LeRobot's state-based diffusion policy needs both).
    pub fn new(obs_dim: usize, state: Vec<usize>) -> Result<Self, PolicyError> {
        let bad = |reason: &str| PolicyError::ObsSplit {
            obs_dim,
            state: state.clone(),
            reason: reason.into(),
        };
        if state.is_empty() {
            return Err(bad("observation.state needs at least one dimension"));
        }
        if state.len() >= obs_dim {
            return Err(bad(
                "observation.environment_state needs at least one dimension",
            ));
        }
        if state.iter().any(|&d| d >= obs_dim) {
            return Err(bad("a state dimension is out of range"));
        }
        if state.iter().collect::<BTreeSet<_>>().len() != state.len() {
            return Err(bad("a state dimension is repeated"));
        }
        Ok(Self { obs_dim, state })
    }

    /// PushT's keypoints (`[20]`): the agent's x, y (dimensions 18, 19) are the state, the 18
    /// keypoint values the environment state.
    pub fn pusht_keypoints() -> Self {
        Self {
            obs_dim: 20,
            state: vec![18, 19],
        }
    }

    /// The default split of a policy: [`Self::pusht_keypoints`] for `observation.keypoints` `[20]`,
    /// the leading state dimensions for a policy imported with [`CONCAT_OBS_KEY`].
    ///
    /// # Errors
    /// [`PolicyError::ObsSplit`] when there is no default (name the state dimensions instead).
    pub fn default_for(config: &DiffusionPolicyConfig) -> Result<Self, PolicyError> {
        if config.obs_key == columns::OBSERVATION_KEYPOINTS && config.obs_dim == 20 {
            return Ok(Self::pusht_keypoints());
        }
        Err(PolicyError::ObsSplit {
            obs_dim: config.obs_dim,
            state: Vec::new(),
            reason: format!(
                "no default split of {} into observation.state and observation.environment_state: name the state dimensions",
                config.obs_key
            ),
        })
    }

    /// Observation dimension.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// The state dimensions.
    pub fn state(&self) -> &[usize] {
        &self.state
    }

    /// The environment-state dimensions.
    pub fn env(&self) -> Vec<usize> {
        (0..self.obs_dim)
            .filter(|d| !self.state.contains(d))
            .collect()
    }

    /// `order[j]`: the vigil dimension at position `j` of LeRobot's per-step `[state, env_state]`.
    pub fn lerobot_order(&self) -> Vec<usize> {
        let mut order = self.state.clone();
        order.extend(self.env());
        order
    }
}

/// A feature of LeRobot's `input_features` / `output_features`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Feature {
    /// `STATE`, `ENV`, `VISUAL`, `ACTION`, ...
    #[serde(rename = "type")]
    pub kind: String,
    /// The shape.
    pub shape: Vec<usize>,
}

/// An ordered JSON object (LeRobot's feature and normalisation maps keep their order).
#[derive(Debug, Clone, PartialEq)]
pub struct Ordered<V>(pub Vec<(String, V)>);

impl<V> Default for Ordered<V> {
    fn default() -> Self {
        Self(Vec::new())
    }
}

impl<V> Ordered<V> {
    /// The value of `key`.
    pub fn get(&self, key: &str) -> Option<&V> {
        self.0.iter().find(|(k, _)| k == key).map(|(_, v)| v)
    }
}

impl<V: Serialize> Serialize for Ordered<V> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut map = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            map.serialize_entry(k, v)?;
        }
        map.end()
    }
}

impl<'de, V: Deserialize<'de>> Deserialize<'de> for Ordered<V> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V2<V>(std::marker::PhantomData<V>);
        impl<'de, V: Deserialize<'de>> Visitor<'de> for V2<V> {
            type Value = Ordered<V>;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("an object")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut a: A) -> Result<Self::Value, A::Error> {
                let mut out = Vec::new();
                while let Some((k, v)) = a.next_entry::<String, V>()? {
                    out.push((k, v));
                }
                Ok(Ordered(out))
            }
        }
        d.deserialize_map(V2(std::marker::PhantomData))
    }
}

/// LeRobot 0.4.4's `DiffusionConfig` as its `config.json` holds it, fields in its order; missing
/// fields take LeRobot's defaults, fields of other releases are ignored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
#[allow(missing_docs, clippy::struct_excessive_bools)]
pub struct LeRobotDiffusionConfig {
    /// The policy type (`diffusion`).
    #[serde(rename = "type")]
    pub kind: String,
    pub n_obs_steps: usize,
    pub input_features: Ordered<Feature>,
    pub output_features: Ordered<Feature>,
    pub device: Option<String>,
    pub use_amp: bool,
    pub use_peft: bool,
    pub push_to_hub: bool,
    pub repo_id: Option<String>,
    pub private: Option<bool>,
    pub tags: Option<Vec<String>>,
    pub license: Option<String>,
    pub pretrained_path: Option<String>,
    pub horizon: usize,
    pub n_action_steps: usize,
    /// Feature type -> `MIN_MAX`, `MEAN_STD`, ...
    pub normalization_mapping: Ordered<String>,
    pub drop_n_last_frames: usize,
    pub vision_backbone: String,
    pub resize_shape: Option<Vec<usize>>,
    pub crop_ratio: f64,
    pub crop_shape: Option<Vec<usize>>,
    pub crop_is_random: bool,
    pub pretrained_backbone_weights: Option<String>,
    pub use_group_norm: bool,
    pub spatial_softmax_num_keypoints: usize,
    pub use_separate_rgb_encoder_per_camera: bool,
    pub down_dims: Vec<usize>,
    pub kernel_size: usize,
    pub n_groups: usize,
    pub diffusion_step_embed_dim: usize,
    pub use_film_scale_modulation: bool,
    pub noise_scheduler_type: String,
    pub num_train_timesteps: usize,
    pub beta_schedule: String,
    pub beta_start: f64,
    pub beta_end: f64,
    pub prediction_type: String,
    pub clip_sample: bool,
    pub clip_sample_range: f64,
    pub num_inference_steps: Option<usize>,
    pub compile_model: bool,
    pub compile_mode: String,
    pub do_mask_loss_for_padding: bool,
    pub optimizer_lr: f64,
    pub optimizer_betas: Vec<f64>,
    pub optimizer_eps: f64,
    pub optimizer_weight_decay: f64,
    pub scheduler_name: String,
    pub scheduler_warmup_steps: usize,
}

impl Default for LeRobotDiffusionConfig {
    /// LeRobot 0.4.4's defaults.
    fn default() -> Self {
        let s = |v: &str| v.to_string();
        Self {
            kind: s("diffusion"),
            n_obs_steps: 2,
            input_features: Ordered::default(),
            output_features: Ordered::default(),
            device: None,
            use_amp: false,
            use_peft: false,
            push_to_hub: true,
            repo_id: None,
            private: None,
            tags: None,
            license: None,
            pretrained_path: None,
            horizon: 16,
            n_action_steps: 8,
            normalization_mapping: Ordered(vec![
                (s("VISUAL"), s("MEAN_STD")),
                (s("STATE"), s("MIN_MAX")),
                (s("ACTION"), s("MIN_MAX")),
            ]),
            drop_n_last_frames: 7,
            vision_backbone: s("resnet18"),
            resize_shape: None,
            crop_ratio: 1.0,
            crop_shape: None,
            crop_is_random: true,
            pretrained_backbone_weights: None,
            use_group_norm: true,
            spatial_softmax_num_keypoints: 32,
            use_separate_rgb_encoder_per_camera: false,
            down_dims: vec![512, 1024, 2048],
            kernel_size: 5,
            n_groups: 8,
            diffusion_step_embed_dim: 128,
            use_film_scale_modulation: true,
            noise_scheduler_type: s("DDPM"),
            num_train_timesteps: 100,
            beta_schedule: s("squaredcos_cap_v2"),
            beta_start: 1e-4,
            beta_end: 0.02,
            prediction_type: s("epsilon"),
            clip_sample: true,
            clip_sample_range: 1.0,
            num_inference_steps: None,
            compile_model: false,
            compile_mode: s("reduce-overhead"),
            do_mask_loss_for_padding: false,
            optimizer_lr: 1e-4,
            optimizer_betas: vec![0.95, 0.999],
            optimizer_eps: 1e-8,
            optimizer_weight_decay: 1e-6,
            scheduler_name: s("cosine"),
            scheduler_warmup_steps: 500,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Processor pipelines (written in LeRobot's key order)

#[derive(Serialize)]
struct Pipeline {
    name: &'static str,
    steps: Vec<PipelineStep>,
}

#[derive(Serialize)]
struct PipelineStep {
    registry_name: &'static str,
    config: StepConfig,
    #[serde(skip_serializing_if = "Option::is_none")]
    state_file: Option<&'static str>,
}

#[derive(Serialize)]
#[serde(untagged)]
enum StepConfig {
    Rename {
        rename_map: Ordered<String>,
    },
    Empty {},
    Device {
        device: &'static str,
        float_dtype: Option<String>,
    },
    Normalizer {
        eps: f64,
        features: Ordered<Feature>,
        norm_map: Ordered<String>,
    },
}

impl PipelineStep {
    fn new(registry_name: &'static str, config: StepConfig) -> Self {
        Self {
            registry_name,
            config,
            state_file: None,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Export

/// What [`export_lerobot`] wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExportSummary {
    /// The output folder.
    pub dir: PathBuf,
    /// Tensors written to `model.safetensors`.
    pub tensors: usize,
    /// `observation.state` dimension.
    pub state_dim: usize,
    /// `observation.environment_state` dimension.
    pub env_state_dim: usize,
    /// The files written, in order.
    pub files: Vec<String>,
}

fn feature(kind: &str, dim: usize) -> Feature {
    Feature {
        kind: kind.into(),
        shape: vec![dim],
    }
}

fn export_norm_map() -> Ordered<String> {
    let s = |v: &str| v.to_string();
    Ordered(vec![
        (s("VISUAL"), s("MEAN_STD")),
        (s("STATE"), s("MIN_MAX")),
        (s("ENV"), s("MIN_MAX")),
        (s("ACTION"), s("MIN_MAX")),
    ])
}

/// The LeRobot `config.json` of a vigil policy under an observation split.
///
/// # Errors
/// [`PolicyError::ObsSplit`] if the split does not fit the policy; [`PolicyError::Config`] for a
/// policy LeRobot cannot express (its horizon check is `horizon % 2^len(down_dims) == 0`).
pub fn lerobot_config(
    config: &DiffusionPolicyConfig,
    split: &ObsSplit,
) -> Result<LeRobotDiffusionConfig, PolicyError> {
    if split.obs_dim != config.obs_dim {
        return Err(PolicyError::ObsSplit {
            obs_dim: split.obs_dim,
            state: split.state.clone(),
            reason: format!("the policy observes {} dimensions", config.obs_dim),
        });
    }
    let factor = 1usize << config.unet.down_dims.len();
    if !config.horizon.is_multiple_of(factor) {
        return Err(PolicyError::Config(format!(
            "horizon {} is not a multiple of 2^len(down_dims) = {factor}, which LeRobot's DiffusionConfig requires",
            config.horizon
        )));
    }
    let (noise_scheduler_type, num_inference_steps) = match config.sampler {
        Sampler::Ddim { steps } => ("DDIM", Some(steps)),
        Sampler::Ddpm => ("DDPM", None),
    };
    let beta_schedule = match config.schedule.beta_schedule {
        BetaSchedule::SquaredcosCapV2 => "squaredcos_cap_v2",
        BetaSchedule::Linear => "linear",
    };
    Ok(LeRobotDiffusionConfig {
        n_obs_steps: config.n_obs_steps,
        input_features: Ordered(vec![
            (OBS_STATE.into(), feature("STATE", split.state.len())),
            (
                OBS_ENV_STATE.into(),
                feature("ENV", split.obs_dim - split.state.len()),
            ),
        ]),
        output_features: Ordered(vec![(ACTION.into(), feature("ACTION", config.action_dim))]),
        device: Some("cpu".into()),
        push_to_hub: false,
        horizon: config.horizon,
        n_action_steps: config.n_action_steps,
        normalization_mapping: export_norm_map(),
        drop_n_last_frames: config.horizon - config.n_action_steps - config.n_obs_steps + 1,
        down_dims: config.unet.down_dims.clone(),
        kernel_size: config.unet.kernel_size,
        n_groups: config.unet.n_groups,
        diffusion_step_embed_dim: config.unet.diffusion_step_embed_dim,
        use_film_scale_modulation: config.unet.cond_predict_scale,
        noise_scheduler_type: noise_scheduler_type.into(),
        num_train_timesteps: config.schedule.num_train_timesteps,
        beta_schedule: beta_schedule.into(),
        beta_start: config.schedule.beta_start,
        beta_end: config.schedule.beta_end,
        prediction_type: "epsilon".into(),
        clip_sample: config.schedule.clip_sample,
        clip_sample_range: 1.0,
        num_inference_steps,
        ..LeRobotDiffusionConfig::default()
    })
}

/// A named tensor in PyTorch layout: name, shape, values.
pub type NamedTensor = (String, Vec<usize>, Vec<f32>);

/// Column permutation of the global-conditioning inputs: `perm[lerobot column] = vigil column`,
/// over `n_obs` steps of `order.len()` values.
fn cond_permutation(order: &[usize], n_obs: usize) -> Vec<usize> {
    let d = order.len();
    (0..n_obs)
        .flat_map(|t| order.iter().map(move |&o| t * d + o))
        .collect()
}

fn is_cond_encoder_weight(vigil_name: &str) -> bool {
    vigil_name.ends_with(".cond_encoder.1.weight")
}

/// The tensors of `model.safetensors` for a policy: LeRobot's names, PyTorch layouts, the FiLM
/// conditioning columns in LeRobot's order.
///
/// # Errors
/// [`PolicyError::ObsSplit`] if the split does not fit the policy.
pub fn lerobot_tensors(
    policy: &DiffusionPolicy,
    split: &ObsSplit,
) -> Result<Vec<NamedTensor>, PolicyError> {
    let config = policy.config();
    if split.obs_dim != config.obs_dim {
        return Err(PolicyError::ObsSplit {
            obs_dim: split.obs_dim,
            state: split.state.clone(),
            reason: format!("the policy observes {} dimensions", config.obs_dim),
        });
    }
    let perm = cond_permutation(&split.lerobot_order(), config.n_obs_steps);
    let dsed = config.unet.diffusion_step_embed_dim;
    Ok(policy
        .params()
        .torch_tensors("")
        .into_iter()
        .map(|(name, shape, values)| {
            let values = if is_cond_encoder_weight(&name) {
                permute_columns(&values, &shape, dsed, &perm, Direction::ToLeRobot)
            } else {
                values
            };
            (to_lerobot_name(&name), shape, values)
        })
        .collect())
}

#[derive(Clone, Copy)]
enum Direction {
    ToLeRobot,
    ToVigil,
}

/// Permutes the global-conditioning columns (after the first `skip`) of a `[out, in]` weight.
fn permute_columns(
    values: &[f32],
    shape: &[usize],
    skip: usize,
    perm: &[usize],
    dir: Direction,
) -> Vec<f32> {
    let cols = shape[1];
    let mut out = values.to_vec();
    for row in 0..shape[0] {
        let r = &values[row * cols..(row + 1) * cols];
        let o = &mut out[row * cols..(row + 1) * cols];
        for (j, &v) in perm.iter().enumerate() {
            match dir {
                Direction::ToLeRobot => o[skip + j] = r[skip + v],
                Direction::ToVigil => o[skip + v] = r[skip + j],
            }
        }
    }
    out
}

/// `[min, max]` of an affine normaliser, per dimension.
fn min_max(n: &RangeNormalizer, dims: &[usize]) -> (Vec<f32>, Vec<f32>) {
    dims.iter()
        .map(|&d| {
            let (scale, offset) = (f64::from(n.scale[d]), f64::from(n.offset[d]));
            (
                ((-1.0 - offset) / scale) as f32,
                ((1.0 - offset) / scale) as f32,
            )
        })
        .unzip()
}

fn check_normalizer(n: &RangeNormalizer, which: &str) -> Result<(), PolicyError> {
    for (d, &s) in n.scale.iter().enumerate() {
        if !(s.is_finite() && s != 0.0 && n.offset[d].is_finite()) {
            return Err(PolicyError::Config(format!(
                "{which}.scale[{d}] = {s}, offset {}: not expressible as a LeRobot min/max",
                n.offset[d]
            )));
        }
    }
    Ok(())
}

/// Writes `policy` as a LeRobot 0.4.4 `pretrained_model` folder in `out` (created if missing; every
/// file written atomically). The policy's action becomes LeRobot's `action`.
///
/// # Errors
/// [`PolicyError::ObsSplit`] / [`PolicyError::Config`] for a policy or split LeRobot cannot
/// express; [`PolicyError::Io`] / [`PolicyError::Nn`] naming the file that could not be written.
pub fn export_lerobot(
    policy: &DiffusionPolicy,
    split: &ObsSplit,
    out: &Path,
) -> Result<ExportSummary, PolicyError> {
    let config = policy.config();
    let lr_config = lerobot_config(config, split)?;
    check_normalizer(&config.obs_normalizer, "obs_normalizer")?;
    check_normalizer(&config.action_normalizer, "action_normalizer")?;
    let tensors = lerobot_tensors(policy, split)?;

    let staging = staging_dir(out)?;
    let write_json = |name: &str, value: &dyn erased_json::Json| -> Result<(), PolicyError> {
        let text = value
            .to_pretty(if name == CONFIG_FILE { 4 } else { 2 })
            .map_err(|e| PolicyError::Config(format!("{name}: {e}")))?;
        vigil_nn::write_atomic(&staging.join(name), text.as_bytes())?;
        Ok(())
    };
    write_safetensors(&staging.join(MODEL_FILE), &tensors, None)?;
    write_json(CONFIG_FILE, &lr_config)?;

    let (state_min, state_max) = min_max(&config.obs_normalizer, &split.state);
    let (env_min, env_max) = min_max(&config.obs_normalizer, &split.env());
    let all: Vec<usize> = (0..config.action_dim).collect();
    let (act_min, act_max) = min_max(&config.action_normalizer, &all);
    let stats = vec![
        (format!("{ACTION}.max"), act_max),
        (format!("{ACTION}.min"), act_min),
        (format!("{OBS_ENV_STATE}.max"), env_max),
        (format!("{OBS_ENV_STATE}.min"), env_min),
        (format!("{OBS_STATE}.max"), state_max),
        (format!("{OBS_STATE}.min"), state_min),
    ]
    .into_iter()
    .map(|(k, v)| (k, vec![v.len()], v))
    .collect::<Vec<_>>();
    write_safetensors(&staging.join(PREPROCESSOR_STATE_FILE), &stats, None)?;
    write_safetensors(&staging.join(POSTPROCESSOR_STATE_FILE), &stats, None)?;

    let mut all_features = lr_config.input_features.clone();
    all_features.0.extend(lr_config.output_features.0.clone());
    let device = || StepConfig::Device {
        device: "cpu",
        float_dtype: None,
    };
    let pre = Pipeline {
        name: "policy_preprocessor",
        steps: vec![
            PipelineStep::new(
                "rename_observations_processor",
                StepConfig::Rename {
                    rename_map: Ordered::default(),
                },
            ),
            PipelineStep::new("to_batch_processor", StepConfig::Empty {}),
            PipelineStep::new("device_processor", device()),
            PipelineStep {
                state_file: Some(PREPROCESSOR_STATE_FILE),
                ..PipelineStep::new(
                    NORMALIZER_STEP,
                    StepConfig::Normalizer {
                        eps: DEFAULT_EPS,
                        features: all_features,
                        norm_map: export_norm_map(),
                    },
                )
            },
        ],
    };
    let post = Pipeline {
        name: "policy_postprocessor",
        steps: vec![
            PipelineStep {
                state_file: Some(POSTPROCESSOR_STATE_FILE),
                ..PipelineStep::new(
                    UNNORMALIZER_STEP,
                    StepConfig::Normalizer {
                        eps: DEFAULT_EPS,
                        features: lr_config.output_features.clone(),
                        norm_map: export_norm_map(),
                    },
                )
            },
            PipelineStep::new("device_processor", device()),
        ],
    };
    write_json(PREPROCESSOR_FILE, &pre)?;
    write_json(POSTPROCESSOR_FILE, &post)?;
    commit_staged(
        &staging,
        out,
        &[
            MODEL_FILE,
            PREPROCESSOR_STATE_FILE,
            POSTPROCESSOR_STATE_FILE,
            PREPROCESSOR_FILE,
            POSTPROCESSOR_FILE,
        ],
        CONFIG_FILE,
    )?;
    Ok(ExportSummary {
        dir: out.to_path_buf(),
        tensors: tensors.len(),
        state_dim: split.state.len(),
        env_state_dim: split.obs_dim - split.state.len(),
        files: [
            MODEL_FILE,
            CONFIG_FILE,
            PREPROCESSOR_STATE_FILE,
            POSTPROCESSOR_STATE_FILE,
            PREPROCESSOR_FILE,
            POSTPROCESSOR_FILE,
        ]
        .map(String::from)
        .to_vec(),
    })
}

const STAGING: &str = ".vigil-staging";

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> PolicyError + '_ {
    move |source| PolicyError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// A fresh staging directory inside `out` (same file system, so the final renames are atomic).
fn staging_dir(out: &Path) -> Result<PathBuf, PolicyError> {
    let staging = out.join(STAGING);
    if staging.exists() {
        std::fs::remove_dir_all(&staging).map_err(io_err(&staging))?;
    }
    std::fs::create_dir_all(&staging).map_err(io_err(&staging))?;
    Ok(staging)
}

/// Moves the staged files into `out`: the config (`last`) is removed first and renamed in last, so an
/// interrupted write leaves a folder without a config (refused by both loaders), never new weights
/// under an old config or the other way round.
fn commit_staged(
    staging: &Path,
    out: &Path,
    files: &[&str],
    last: &str,
) -> Result<(), PolicyError> {
    let target = out.join(last);
    if target.exists() {
        std::fs::remove_file(&target).map_err(io_err(&target))?;
    }
    for name in files.iter().chain(std::iter::once(&last)) {
        let to = out.join(name);
        std::fs::rename(staging.join(name), &to).map_err(io_err(&to))?;
    }
    std::fs::remove_dir(staging).map_err(io_err(staging))?;
    Ok(())
}

/// Pretty JSON with a chosen indent (LeRobot writes `config.json` with 4 spaces, the pipelines with 2).
mod erased_json {
    use serde::Serialize;

    pub(super) trait Json {
        fn to_pretty(&self, indent: usize) -> Result<String, serde_json::Error>;
    }

    impl<T: Serialize> Json for T {
        fn to_pretty(&self, indent: usize) -> Result<String, serde_json::Error> {
            let pad = vec![b' '; indent];
            let fmt = serde_json::ser::PrettyFormatter::with_indent(&pad);
            let mut buf = Vec::new();
            let mut ser = serde_json::Serializer::with_formatter(&mut buf, fmt);
            self.serialize(&mut ser)?;
            // serde_json writes UTF-8 only.
            Ok(String::from_utf8_lossy(&buf).into_owned())
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Import

/// What [`import_lerobot`] read.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImportSummary {
    /// The LeRobot folder.
    pub source: PathBuf,
    /// The vigil observation key of the imported policy.
    pub obs_key: String,
    /// `observation.state` dimension.
    pub state_dim: usize,
    /// `observation.environment_state` dimension.
    pub env_state_dim: usize,
    /// Tensors read.
    pub tensors: usize,
    /// The sampler (`ddim-K` or `ddpm`).
    pub sampler: String,
    /// The normalisation mode of each feature (`observation.state` -> `MIN_MAX`, ...).
    pub normalization: Vec<(String, String)>,
}

fn field_err(path: &Path, field: &str, value: impl fmt::Display, reason: &str) -> PolicyError {
    PolicyError::LeRobotField {
        path: path.to_path_buf(),
        field: field.to_string(),
        value: value.to_string(),
        reason: reason.to_string(),
    }
}

fn read_json(path: &Path) -> Result<Value, PolicyError> {
    let text = std::fs::read_to_string(path).map_err(|source| PolicyError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| PolicyError::Parse {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Reads and checks a LeRobot `config.json`: a state-based diffusion policy that vigil can run.
///
/// # Errors
/// [`PolicyError::LeRobotField`] naming the file, field and value that vigil cannot take.
pub fn read_lerobot_config(path: &Path) -> Result<LeRobotDiffusionConfig, PolicyError> {
    let value = read_json(path)?;
    let kind = value.get("type").cloned().unwrap_or(Value::Null);
    if kind != Value::String("diffusion".into()) {
        return Err(field_err(
            path,
            "type",
            kind,
            "vigil imports LeRobot diffusion policies only",
        ));
    }
    let c: LeRobotDiffusionConfig = match serde_json::from_value(value.clone()) {
        Ok(c) => c,
        Err(e) => {
            // serde_json's message names the type, not the field: find the field that fails alone.
            let field = value.as_object().and_then(|o| {
                o.iter().find_map(|(k, v)| {
                    let one = Value::Object([(k.clone(), v.clone())].into_iter().collect());
                    serde_json::from_value::<LeRobotDiffusionConfig>(one)
                        .is_err()
                        .then(|| (k.clone(), v.clone()))
                })
            });
            return Err(match field {
                Some((k, v)) => field_err(path, &k, v, &e.to_string()),
                None => PolicyError::Parse {
                    path: path.to_path_buf(),
                    message: e.to_string(),
                },
            });
        }
    };
    for (key, f) in &c.input_features.0 {
        let field = format!("input_features.{key}");
        if f.kind == "VISUAL" || key.starts_with("observation.image") {
            return Err(field_err(
                path,
                &field,
                format!("{} {:?}", f.kind, f.shape),
                "image-based policies are not supported (vigil's diffusion policy has no image encoder)",
            ));
        }
        let ok =
            (key == OBS_STATE && f.kind == "STATE") || (key == OBS_ENV_STATE && f.kind == "ENV");
        if !ok {
            return Err(field_err(
                path,
                &field,
                &f.kind,
                "expected observation.state (STATE) and observation.environment_state (ENV) only",
            ));
        }
        if f.shape.len() != 1 || f.shape[0] == 0 {
            return Err(field_err(
                path,
                &format!("{field}.shape"),
                format!("{:?}", f.shape),
                "expected a non-empty vector",
            ));
        }
    }
    for key in [OBS_STATE, OBS_ENV_STATE] {
        if c.input_features.get(key).is_none() {
            return Err(field_err(
                path,
                "input_features",
                format!(
                    "{:?}",
                    c.input_features
                        .0
                        .iter()
                        .map(|(k, _)| k)
                        .collect::<Vec<_>>()
                ),
                &format!("{key} is missing"),
            ));
        }
    }
    match c.output_features.0.as_slice() {
        [(key, f)]
            if key == ACTION && f.kind == "ACTION" && f.shape.len() == 1 && f.shape[0] > 0 => {}
        other => {
            return Err(field_err(
                path,
                "output_features",
                format!("{other:?}"),
                "expected exactly action (ACTION) with a vector shape",
            ));
        }
    }
    if c.prediction_type != "epsilon" {
        return Err(field_err(
            path,
            "prediction_type",
            &c.prediction_type,
            "vigil's sampler predicts epsilon",
        ));
    }
    if c.clip_sample && c.clip_sample_range != 1.0 {
        return Err(field_err(
            path,
            "clip_sample_range",
            c.clip_sample_range,
            "vigil clips the sample to [-1, 1]",
        ));
    }
    if !matches!(c.beta_schedule.as_str(), "squaredcos_cap_v2" | "linear") {
        return Err(field_err(
            path,
            "beta_schedule",
            &c.beta_schedule,
            "vigil has squaredcos_cap_v2 and linear",
        ));
    }
    match c.noise_scheduler_type.as_str() {
        "DDIM" => {}
        "DDPM" => {
            if let Some(n) = c.num_inference_steps
                && n != c.num_train_timesteps
            {
                return Err(field_err(
                    path,
                    "num_inference_steps",
                    n,
                    "vigil's DDPM visits every training timestep (num_inference_steps = num_train_timesteps or null)",
                ));
            }
        }
        other => {
            return Err(field_err(
                path,
                "noise_scheduler_type",
                other,
                "expected DDPM or DDIM",
            ));
        }
    }
    if c.num_inference_steps == Some(0) {
        return Err(field_err(
            path,
            "num_inference_steps",
            0,
            "must be positive",
        ));
    }
    if c.num_train_timesteps == 0 {
        return Err(field_err(
            path,
            "num_train_timesteps",
            0,
            "must be positive",
        ));
    }
    if let Some(n) = c.num_inference_steps
        && n > c.num_train_timesteps
    {
        return Err(field_err(
            path,
            "num_inference_steps",
            n,
            "exceeds num_train_timesteps",
        ));
    }
    Ok(c)
}

fn dim_of(c: &LeRobotDiffusionConfig, key: &str) -> usize {
    c.input_features
        .get(key)
        .or_else(|| c.output_features.get(key))
        .map_or(0, |f| f.shape[0])
}

/// One step of a processor pipeline file that normalises.
struct NormalizerStep {
    file: PathBuf,
    index: usize,
    eps: f64,
    norm_map: HashMap<String, String>,
    feature_types: HashMap<String, String>,
    only_keys: Option<BTreeSet<String>>,
    stats: HashMap<String, (Vec<usize>, Vec<f32>)>,
    stats_file: PathBuf,
}

fn read_normalizer_step(
    dir: &Path,
    file_name: &str,
    registry_name: &str,
    allowed: &[&str],
) -> Result<NormalizerStep, PolicyError> {
    let file = dir.join(file_name);
    if !file.exists() {
        let legacy = dir.join(MODEL_FILE);
        return Err(field_err(
            &file,
            "(file)",
            "missing",
            &format!(
                "a LeRobot 0.4 policy folder has its normalisation in processor pipelines; a folder \
                 without them is older than 0.4 (statistics inside {}), convert it with LeRobot's \
                 lerobot.processor.migrate_policy_normalization",
                legacy.display()
            ),
        ));
    }
    let value = read_json(&file)?;
    let steps = value
        .get("steps")
        .and_then(Value::as_array)
        .ok_or_else(|| field_err(&file, "steps", "missing", "expected a list of steps"))?;
    let mut found = None;
    for (i, step) in steps.iter().enumerate() {
        let name = step
            .get("registry_name")
            .and_then(Value::as_str)
            .unwrap_or("");
        if name == registry_name {
            if found.is_some() {
                return Err(field_err(
                    &file,
                    &format!("steps[{i}].registry_name"),
                    name,
                    "more than one normalisation step",
                ));
            }
            found = Some((i, step));
        } else if !allowed.contains(&name) {
            let shown = step
                .get("registry_name")
                .or_else(|| step.get("class"))
                .cloned()
                .unwrap_or(Value::Null);
            return Err(field_err(
                &file,
                &format!("steps[{i}].registry_name"),
                shown,
                &format!(
                    "vigil knows the steps {registry_name}, {} of LeRobot {LEROBOT_VERSION}'s diffusion pipelines",
                    allowed.join(", ")
                ),
            ));
        }
    }
    let (index, step) = found.ok_or_else(|| {
        field_err(
            &file,
            "steps",
            format!("{} steps", steps.len()),
            &format!("no {registry_name} step"),
        )
    })?;
    let cfg = step.get("config").cloned().unwrap_or(Value::Null);
    let eps = match cfg.get("eps") {
        None => DEFAULT_EPS,
        Some(v) => v.as_f64().ok_or_else(|| {
            field_err(
                &file,
                &format!("steps[{index}].config.eps"),
                v,
                "expected a number",
            )
        })?,
    };
    let strings = |key: &str| -> Result<HashMap<String, String>, PolicyError> {
        let Some(obj) = cfg.get(key) else {
            return Ok(HashMap::new());
        };
        let obj = obj.as_object().ok_or_else(|| {
            field_err(
                &file,
                &format!("steps[{index}].config.{key}"),
                obj,
                "expected an object",
            )
        })?;
        obj.iter()
            .map(|(k, v)| {
                let v = if key == "features" {
                    v.get("type")
                } else {
                    Some(v)
                };
                v.and_then(Value::as_str)
                    .map(|s| (k.clone(), s.to_string()))
                    .ok_or_else(|| {
                        field_err(
                            &file,
                            &format!("steps[{index}].config.{key}.{k}"),
                            v.cloned().unwrap_or(Value::Null),
                            "expected a string",
                        )
                    })
            })
            .collect()
    };
    let norm_map = strings("norm_map")?;
    let feature_types = strings("features")?;
    let only_keys = match cfg.get("normalize_observation_keys") {
        None | Some(Value::Null) => None,
        Some(v) => Some(
            v.as_array()
                .ok_or_else(|| {
                    field_err(
                        &file,
                        &format!("steps[{index}].config.normalize_observation_keys"),
                        v,
                        "expected a list",
                    )
                })?
                .iter()
                .filter_map(|k| k.as_str().map(String::from))
                .collect(),
        ),
    };
    let (stats, stats_file) = match step.get("state_file") {
        None | Some(Value::Null) => (HashMap::new(), file.clone()),
        Some(v) => {
            let name = v.as_str().ok_or_else(|| {
                field_err(
                    &file,
                    &format!("steps[{index}].state_file"),
                    v,
                    "expected a file name",
                )
            })?;
            let path = dir.join(name);
            let (tensors, _) = read_safetensors(&path)?;
            (tensors, path)
        }
    };
    Ok(NormalizerStep {
        file,
        index,
        eps,
        norm_map,
        feature_types,
        only_keys,
        stats,
        stats_file,
    })
}

impl NormalizerStep {
    /// The affine normaliser `(scale, offset)` per dimension of `key` (`dim` values) and its mode, as
    /// LeRobot applies it: the mode of the feature's type, identity when the type has none or the
    /// statistics lack the feature.
    fn affine(
        &self,
        key: &str,
        dim: usize,
        is_action: bool,
    ) -> Result<(Vec<f32>, Vec<f32>, String), PolicyError> {
        let identity = || (vec![1f32; dim], vec![0f32; dim], "IDENTITY".to_string());
        if !is_action && self.only_keys.as_ref().is_some_and(|k| !k.contains(key)) {
            return Ok(identity());
        }
        let Some(kind) = self.feature_types.get(key) else {
            return Ok(identity());
        };
        let mode = self
            .norm_map
            .get(kind)
            .cloned()
            .unwrap_or_else(|| "IDENTITY".into());
        let has_stats = self
            .stats
            .keys()
            .any(|k| k.rsplit_once('.').is_some_and(|(f, _)| f == key));
        if mode == "IDENTITY" || !has_stats {
            return Ok(identity());
        }
        let stat = |name: &str| -> Result<Vec<f64>, PolicyError> {
            let full = format!("{key}.{name}");
            let (shape, values) =
                self.stats
                    .get(&full)
                    .ok_or_else(|| PolicyError::LeRobotTensor {
                        path: self.stats_file.clone(),
                        name: full.clone(),
                        expected: format!("[{dim}] ({mode} needs it)"),
                        actual: "missing".into(),
                    })?;
            if values.len() != dim {
                return Err(PolicyError::LeRobotTensor {
                    path: self.stats_file.clone(),
                    name: full,
                    expected: format!("[{dim}]"),
                    actual: format!("{shape:?}"),
                });
            }
            Ok(values.iter().map(|&v| f64::from(v)).collect())
        };
        let eps = self.eps;
        let (scale, offset): (Vec<f64>, Vec<f64>) = match mode.as_str() {
            "MIN_MAX" | "QUANTILES" | "QUANTILE10" => {
                let (lo, hi) = match mode.as_str() {
                    "MIN_MAX" => ("min", "max"),
                    "QUANTILES" => ("q01", "q99"),
                    _ => ("q10", "q90"),
                };
                let (lo, hi) = (stat(lo)?, stat(hi)?);
                lo.iter()
                    .zip(&hi)
                    .map(|(&lo, &hi)| {
                        let d = if hi - lo == 0.0 { eps } else { hi - lo };
                        (2.0 / d, -2.0 * lo / d - 1.0)
                    })
                    .unzip()
            }
            "MEAN_STD" => {
                let (mean, std) = (stat("mean")?, stat("std")?);
                mean.iter()
                    .zip(&std)
                    .map(|(&m, &s)| {
                        // LeRobot normalises with `std + eps` and unnormalises with `std`.
                        let d = if is_action && s != 0.0 { s } else { s + eps };
                        (1.0 / d, -m / d)
                    })
                    .unzip()
            }
            other => {
                let kind = self.feature_types.get(key).cloned().unwrap_or_default();
                return Err(field_err(
                    &self.file,
                    &format!("steps[{}].config.norm_map.{kind}", self.index),
                    other,
                    "expected MIN_MAX, MEAN_STD, QUANTILES, QUANTILE10 or IDENTITY",
                ));
            }
        };
        let to32 = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect::<Vec<f32>>();
        let (scale, offset) = (to32(scale), to32(offset));
        if let Some(d) =
            (0..dim).find(|&d| !(scale[d].is_finite() && scale[d] != 0.0 && offset[d].is_finite()))
        {
            return Err(field_err(
                &self.stats_file,
                key,
                format!("dimension {d}: scale {} offset {}", scale[d], offset[d]),
                "the statistics give no invertible normalisation",
            ));
        }
        Ok((scale, offset, mode))
    }
}

/// Reads a state-based LeRobot diffusion policy folder (LeRobot 0.4 layout) into a vigil policy.
/// PushT-shaped policies (`observation.state` `[2]` + `observation.environment_state` `[18]`) become
/// `observation.keypoints` `[20]` policies (keypoints first, then the agent, as vigil's PushT feeds
/// them); any other sizes become [`CONCAT_OBS_KEY`] policies that observe `[state, env_state]`.
///
/// # Errors
/// [`PolicyError::LeRobotField`] for what vigil cannot run (image observations, other policy
/// types, unsupported samplers or normalisations), [`PolicyError::LeRobotTensor`] for missing,
/// unexpected or misshapen tensors, [`PolicyError::Io`] / [`PolicyError::Parse`] naming the file.
pub fn import_lerobot(dir: &Path) -> Result<(DiffusionPolicy, ImportSummary), PolicyError> {
    let config_path = dir.join(CONFIG_FILE);
    let c = read_lerobot_config(&config_path)?;
    let (s, e, a) = (
        dim_of(&c, OBS_STATE),
        dim_of(&c, OBS_ENV_STATE),
        dim_of(&c, ACTION),
    );
    let obs_dim = s + e;
    let (obs_key, split) = if (s, e) == (2, 18) {
        (
            columns::OBSERVATION_KEYPOINTS.to_string(),
            ObsSplit::pusht_keypoints(),
        )
    } else {
        (
            CONCAT_OBS_KEY.to_string(),
            ObsSplit::new(obs_dim, (0..s).collect())?,
        )
    };

    // Normalisation: observations from the pre-processor, actions from the post-processor.
    let pre = read_normalizer_step(
        dir,
        PREPROCESSOR_FILE,
        NORMALIZER_STEP,
        &[
            "rename_observations_processor",
            "to_batch_processor",
            "device_processor",
        ],
    )?;
    let post = read_normalizer_step(
        dir,
        POSTPROCESSOR_FILE,
        UNNORMALIZER_STEP,
        &["device_processor"],
    )?;
    let (ss, so, state_mode) = pre.affine(OBS_STATE, s, false)?;
    let (es, eo, env_mode) = pre.affine(OBS_ENV_STATE, e, false)?;
    let (as_, ao, action_mode) = post.affine(ACTION, a, true)?;
    let order = split.lerobot_order();
    let mut obs_scale = vec![0f32; obs_dim];
    let mut obs_offset = vec![0f32; obs_dim];
    let lr_scale: Vec<f32> = ss.iter().chain(&es).copied().collect();
    let lr_offset: Vec<f32> = so.iter().chain(&eo).copied().collect();
    for (j, &v) in order.iter().enumerate() {
        obs_scale[v] = lr_scale[j];
        obs_offset[v] = lr_offset[j];
    }

    let sampler = match (c.noise_scheduler_type.as_str(), c.num_inference_steps) {
        ("DDIM", steps) => Sampler::Ddim {
            steps: steps.unwrap_or(c.num_train_timesteps),
        },
        _ => Sampler::Ddpm,
    };
    let unet = UnetConfig {
        input_dim: a,
        global_cond_dim: obs_dim * c.n_obs_steps,
        down_dims: c.down_dims.clone(),
        kernel_size: c.kernel_size,
        n_groups: c.n_groups,
        diffusion_step_embed_dim: c.diffusion_step_embed_dim,
        cond_predict_scale: c.use_film_scale_modulation,
    };
    let config = DiffusionPolicyConfig {
        obs_key: obs_key.clone(),
        action_key: columns::ACTION.into(),
        obs_dim,
        action_dim: a,
        horizon: c.horizon,
        n_obs_steps: c.n_obs_steps,
        n_action_steps: c.n_action_steps,
        unet,
        schedule: ScheduleConfig {
            num_train_timesteps: c.num_train_timesteps,
            beta_schedule: if c.beta_schedule == "linear" {
                BetaSchedule::Linear
            } else {
                BetaSchedule::SquaredcosCapV2
            },
            beta_start: c.beta_start,
            beta_end: c.beta_end,
            clip_sample: c.clip_sample,
        },
        sampler,
        obs_normalizer: RangeNormalizer {
            scale: obs_scale,
            offset: obs_offset,
        },
        action_normalizer: RangeNormalizer {
            scale: as_,
            offset: ao,
        },
    };
    config.check().map_err(|err| PolicyError::LeRobotField {
        path: config_path.clone(),
        field: "(sizes)".into(),
        value: format!(
            "horizon {}, n_obs_steps {}, n_action_steps {}, down_dims {:?}",
            c.horizon, c.n_obs_steps, c.n_action_steps, c.down_dims
        ),
        reason: err.to_string(),
    })?;

    let model_path = dir.join(MODEL_FILE);
    let params = read_lerobot_weights(&model_path, &config, &split)?;
    let tensors = params.len();
    let policy = DiffusionPolicy::new(config, params)?;
    let summary = ImportSummary {
        source: dir.to_path_buf(),
        obs_key,
        state_dim: s,
        env_state_dim: e,
        tensors,
        sampler: sampler.to_string(),
        normalization: vec![
            (OBS_STATE.into(), state_mode),
            (OBS_ENV_STATE.into(), env_mode),
            (ACTION.into(), action_mode),
        ],
    };
    Ok((policy, summary))
}

/// Reads LeRobot's `model.safetensors` into the vigil network of `config`: every U-Net tensor
/// exactly once, nothing else.
fn read_lerobot_weights(
    path: &Path,
    config: &DiffusionPolicyConfig,
    split: &ObsSplit,
) -> Result<ParamSet, PolicyError> {
    let (tensors, _) = read_safetensors(path)?;
    if let Some(name) = tensors
        .keys()
        .filter(|k| k.starts_with("diffusion.rgb_encoder"))
        .min()
    {
        return Err(PolicyError::LeRobotTensor {
            path: path.to_path_buf(),
            name: name.clone(),
            expected: "no image encoder".into(),
            actual: "an image encoder tensor (image-based policies are not supported)".into(),
        });
    }
    let (_, mut params) = ConditionalUnet1D::new(&config.unet)?;
    let perm = cond_permutation(&split.lerobot_order(), config.n_obs_steps);
    let dsed = config.unet.diffusion_step_embed_dim;
    let mut renamed = HashMap::with_capacity(tensors.len());
    let mut unexpected = Vec::new();
    for (name, (shape, values)) in tensors {
        // Only names that map back to themselves: no two LeRobot names can land on one vigil name.
        match from_lerobot_name(&name).filter(|v| to_lerobot_name(v) == name) {
            Some(v) => {
                let values = if is_cond_encoder_weight(&v) && shape.len() == 2 {
                    if shape[1] != dsed + perm.len() {
                        return Err(PolicyError::LeRobotTensor {
                            path: path.to_path_buf(),
                            name,
                            expected: format!("{} input columns", dsed + perm.len()),
                            actual: format!("{shape:?}"),
                        });
                    }
                    permute_columns(&values, &shape, dsed, &perm, Direction::ToVigil)
                } else {
                    values
                };
                renamed.insert(v, (name, shape, values));
            }
            None => unexpected.push(name),
        }
    }
    let known: BTreeSet<&str> = params.params().iter().map(|p| p.name.as_str()).collect();
    unexpected.extend(
        renamed
            .iter()
            .filter(|(v, _)| !known.contains(v.as_str()))
            .map(|(_, (n, _, _))| n.clone()),
    );
    unexpected.sort();
    if let Some(first) = unexpected.first() {
        return Err(PolicyError::LeRobotTensor {
            path: path.to_path_buf(),
            name: first.clone(),
            expected: "only the U-Net's tensors of the config's shape".into(),
            actual: format!(
                "unexpected ({} unexpected tensor(s) in all)",
                unexpected.len()
            ),
        });
    }
    for p in params.params() {
        let lr = to_lerobot_name(&p.name);
        match renamed.get(&p.name) {
            None => {
                return Err(PolicyError::LeRobotTensor {
                    path: path.to_path_buf(),
                    name: lr,
                    expected: format!("{:?}", p.torch_shape),
                    actual: "missing".into(),
                });
            }
            Some((_, shape, _)) if shape != &p.torch_shape => {
                return Err(PolicyError::LeRobotTensor {
                    path: path.to_path_buf(),
                    name: lr,
                    expected: format!("{:?}", p.torch_shape),
                    actual: format!("{shape:?}"),
                });
            }
            Some(_) => {}
        }
    }
    let by_name: HashMap<String, (Vec<usize>, Vec<f32>)> = renamed
        .into_iter()
        .map(|(v, (_, shape, values))| (v, (shape, values)))
        .collect();
    params.load_from(&by_name, "", path)?;
    Ok(params)
}

/// [`import_lerobot`], then writes the vigil policy directory (`policy.json`, `model.safetensors`).
///
/// # Errors
/// As [`import_lerobot`]; [`PolicyError::Io`] naming the output.
pub fn import_lerobot_to(dir: &Path, out: &Path) -> Result<ImportSummary, PolicyError> {
    let (policy, summary) = import_lerobot(dir)?;
    let staging = staging_dir(out)?;
    save_policy(&staging, policy.config(), policy.params())?;
    commit_staged(&staging, out, &[WEIGHTS_FILE], POLICY_CONFIG_FILE)?;
    Ok(summary)
}

// ---------------------------------------------------------------------------------------------
// Predictions (comparing against another implementation)

/// Inputs of [`predict`]: one observation window, initial noise and timesteps to probe the network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictRequest {
    /// `[n_obs, obs_dim]` flattened, raw units, in the policy's observation order.
    pub obs_window: Vec<f32>,
    /// Batch size `B`.
    pub batch: usize,
    /// Initial noise `[B, h, A]` flattened (normalised units).
    pub noise: Vec<f32>,
    /// Timesteps at which to report the network's noise prediction on `noise`.
    #[serde(default)]
    pub timesteps: Vec<usize>,
    /// Sampler override (`ddim-10`, `ddpm`); default the policy's.
    #[serde(default)]
    pub sampler: Option<String>,
}

/// One noise prediction of [`PredictResponse`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NoisePrediction {
    /// The timestep.
    pub t: usize,
    /// `[B, h, A]` flattened.
    pub eps: Vec<f32>,
}

/// Outputs of [`predict`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredictResponse {
    /// The sampler used.
    pub sampler: String,
    /// The normalised conditioning of one window (`[n_obs * obs_dim]`, vigil's order).
    pub cond: Vec<f32>,
    /// The denoised chunks `[B, h, A]`, normalised units.
    pub chunk_normalized: Vec<f32>,
    /// The same chunks in raw units.
    pub chunk: Vec<f32>,
    /// The network's noise predictions on the initial noise.
    pub eps: Vec<NoisePrediction>,
}

/// Denoises the given noise and evaluates the network at the given timesteps: what a comparison with
/// another implementation (LeRobot's `conditional_sample` with the same noise) needs.
///
/// # Errors
/// [`PolicyError::Shape`] for wrong lengths; [`PolicyError::Config`] for an unknown sampler or a
/// timestep beyond the schedule.
pub fn predict(
    policy: &DiffusionPolicy,
    request: &PredictRequest,
) -> Result<PredictResponse, PolicyError> {
    let sampler = match &request.sampler {
        None => policy.config().sampler,
        Some(s) => Sampler::parse(s).ok_or_else(|| {
            PolicyError::Config(format!("sampler = {s:?}: expected ddpm or ddim-K"))
        })?,
    };
    let mut rng = vigil_core::rng::seeded(0);
    let chunk_normalized = policy.denoise_from_noise(
        &request.obs_window,
        &request.noise,
        request.batch,
        sampler,
        &mut rng,
    )?;
    let mut chunk = chunk_normalized.clone();
    policy.config().action_normalizer.unnormalize(&mut chunk);
    let eps = request
        .timesteps
        .iter()
        .map(|&t| {
            if t >= policy.schedule().len() {
                return Err(PolicyError::Config(format!(
                    "timesteps: {t} is beyond the schedule's {} steps",
                    policy.schedule().len()
                )));
            }
            Ok(NoisePrediction {
                t,
                eps: policy.predict_noise(&request.obs_window, &request.noise, t, request.batch)?,
            })
        })
        .collect::<Result<_, _>>()?;
    Ok(PredictResponse {
        sampler: sampler.to_string(),
        cond: policy.embed_observation(&request.obs_window)?,
        chunk_normalized,
        chunk,
        eps,
    })
}
