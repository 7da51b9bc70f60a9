//! The metadata side of the format: features, the dataset spec and the `meta/*.json[l]` records.

use std::collections::BTreeMap;
use std::fmt;
use std::fmt::Write as _;

use serde::{Deserialize, Deserializer, Serialize, Serializer};
use serde_json::{Map, Value};

use crate::error::{DataError, Result};

/// The `LeRobot` codebase version this crate writes by default ([`Version::default`]).
pub const CODEBASE_VERSION: &str = "v3.0";
/// Episodes per `data/chunk-XXX/` directory (v2.1), or data files per chunk directory (v3.0), as `LeRobot`.
pub const DEFAULT_CHUNKS_SIZE: usize = 1000;
/// `LeRobot` v2.1's `data_path` template (one file per episode).
pub const DEFAULT_DATA_PATH: &str =
    "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet";

/// The `LeRobot` dataset layouts vigil reads and writes (`codebase_version` of `meta/info.json`).
///
/// * `v2.1`: one parquet file per episode, episode metadata in `meta/*.jsonl`.
/// * `v3.0` (the default, `LeRobot` 0.4 and later): many episodes per size-capped data file
///   (`data/chunk-XXX/file-XXX.parquet`), episode metadata in `meta/episodes/chunk-XXX/file-XXX.parquet`,
///   `meta/tasks.parquet`, `meta/stats.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub enum Version {
    /// `"v2.1"` (also read for `"v2.0"` datasets, whose layout is the same but for the statistics file).
    #[serde(rename = "v2.1")]
    V2_1,
    /// `"v3.0"`.
    #[default]
    #[serde(rename = "v3.0")]
    V3_0,
}

impl Version {
    /// The `codebase_version` string written to `meta/info.json`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::V2_1 => "v2.1",
            Self::V3_0 => "v3.0",
        }
    }

    /// The layout of a dataset whose `meta/info.json` says `codebase_version`: `v2.0` and `v2.1` are the
    /// v2 layout, `v3.0` the v3 one; anything else is `None`.
    pub fn from_codebase_version(codebase_version: &str) -> Option<Self> {
        match codebase_version {
            "v2.0" | "v2.1" => Some(Self::V2_1),
            "v3.0" => Some(Self::V3_0),
            _ => None,
        }
    }
}

impl fmt::Display for Version {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Version {
    type Err = String;

    /// Parses `v2.1` / `2.1` / `v3.0` / `3.0`.
    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        match s {
            "v2.1" | "2.1" => Ok(Self::V2_1),
            "v3.0" | "3.0" => Ok(Self::V3_0),
            other => Err(format!(
                "unknown dataset version `{other}` (vigil writes v2.1 and v3.0)"
            )),
        }
    }
}
/// The default per-frame features, always present, in `LeRobot`'s column order.
pub const DEFAULT_FEATURES: [&str; 5] = [
    "timestamp",
    "frame_index",
    "episode_index",
    "index",
    "task_index",
];

/// The dtype of a feature, as spelled in `meta/info.json`.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum DType {
    /// `float32`.
    Float32,
    /// `float64`.
    Float64,
    /// `int64`.
    Int64,
    /// `bool`.
    Bool,
    /// `string`.
    String,
    /// `image`: PNG bytes per frame, stored as the Hugging Face `Image` struct `{bytes: binary, path: string}`.
    Image,
    /// `video`: frames live in mp4 files, not in the parquet files. Listed, never written by vigil.
    Video,
    /// Any other dtype found in a dataset written elsewhere (e.g. `int32`); kept as is, read leniently.
    Other(String),
}

impl DType {
    /// The name used in `meta/info.json`.
    pub fn as_str(&self) -> &str {
        match self {
            Self::Float32 => "float32",
            Self::Float64 => "float64",
            Self::Int64 => "int64",
            Self::Bool => "bool",
            Self::String => "string",
            Self::Image => "image",
            Self::Video => "video",
            Self::Other(name) => name,
        }
    }

    /// Parses a dtype name; unknown names become [`DType::Other`].
    pub fn parse(name: &str) -> Self {
        match name {
            "float32" => Self::Float32,
            "float64" => Self::Float64,
            "int64" => Self::Int64,
            "bool" => Self::Bool,
            "string" => Self::String,
            "image" => Self::Image,
            "video" => Self::Video,
            other => Self::Other(other.to_owned()),
        }
    }
}

impl fmt::Display for DType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Serialize for DType {
    fn serialize<S: Serializer>(&self, serializer: S) -> std::result::Result<S::Ok, S::Error> {
        serializer.serialize_str(self.as_str())
    }
}

impl<'de> Deserialize<'de> for DType {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> std::result::Result<Self, D::Error> {
        let name = String::deserialize(deserializer)?;
        Ok(Self::parse(&name))
    }
}

/// One feature of `meta/info.json`: `{"dtype": ..., "shape": [...], "names": ...}`.
///
/// `shape` is the per-frame shape: `[1]` is a scalar column, `[n]` a fixed-length list, `[B, h, A]` nested
/// fixed-size lists. For images it is `[height, width, channels]` (informative: the column holds one PNG per
/// frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureSpec {
    /// The element type.
    pub dtype: DType,
    /// The per-frame shape.
    pub shape: Vec<usize>,
    /// Optional names of the elements (`LeRobot` uses a list, or a dict such as `{"motors": [...]}`).
    #[serde(default)]
    pub names: Option<Value>,
    /// Any other keys (e.g. a video feature's `info`), kept as read.
    #[serde(flatten)]
    pub extra: Map<String, Value>,
}

impl FeatureSpec {
    /// A feature with no names.
    pub fn new(dtype: DType, shape: impl Into<Vec<usize>>) -> Self {
        Self {
            dtype,
            shape: shape.into(),
            names: None,
            extra: Map::new(),
        }
    }

    /// Sets `names`.
    #[must_use]
    pub fn with_names(mut self, names: Value) -> Self {
        self.names = Some(names);
        self
    }

    /// Values per frame: the product of `shape` (1 for images and strings, one blob per frame), or `None`
    /// on overflow.
    pub fn values_per_frame(&self) -> Option<usize> {
        match self.dtype {
            DType::Image | DType::Video => Some(1),
            _ => self
                .shape
                .iter()
                .try_fold(1_usize, |acc, &d| acc.checked_mul(d)),
        }
    }

    /// Whether the feature is a scalar column (`shape` `[1]` or `[]`).
    pub fn is_scalar(&self) -> bool {
        self.shape.is_empty() || self.shape == [1]
    }

    /// The shape with scalars normalised to `[1]`.
    pub(crate) fn normalized_shape(&self) -> Vec<usize> {
        if self.is_scalar() {
            vec![1]
        } else {
            self.shape.clone()
        }
    }
}

/// The default features added to every dataset (`timestamp` float32, the four indices int64, all `(1,)`).
pub fn default_features() -> BTreeMap<String, FeatureSpec> {
    DEFAULT_FEATURES
        .iter()
        .map(|&name| {
            let dtype = if name == "timestamp" {
                DType::Float32
            } else {
                DType::Int64
            };
            (name.to_owned(), FeatureSpec::new(dtype, [1]))
        })
        .collect()
}

/// What a [`crate::DatasetWriter`] is asked to write: frame rate, robot, and the user features (the default
/// features are added automatically).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetSpec {
    /// Frames per second; `timestamp` defaults to `frame_index / fps`.
    pub fps: u32,
    /// `robot_type` of `meta/info.json`.
    pub robot_type: String,
    /// The user features by name (e.g. `observation.state`, `action`).
    pub features: BTreeMap<String, FeatureSpec>,
    /// Episodes per chunk directory; [`DEFAULT_CHUNKS_SIZE`] unless changed.
    pub chunks_size: usize,
}

impl DatasetSpec {
    /// A spec with no user features yet.
    pub fn new(fps: u32, robot_type: impl Into<String>) -> Self {
        Self {
            fps,
            robot_type: robot_type.into(),
            features: BTreeMap::new(),
            chunks_size: DEFAULT_CHUNKS_SIZE,
        }
    }

    /// Adds (or replaces) a user feature.
    #[must_use]
    pub fn with_feature(mut self, name: impl Into<String>, feature: FeatureSpec) -> Self {
        self.features.insert(name.into(), feature);
        self
    }

    /// Checks the spec and returns all features, defaults included.
    pub(crate) fn resolved_features(&self) -> Result<BTreeMap<String, FeatureSpec>> {
        let spec_err = |feature: &str, reason: String| DataError::Spec {
            feature: feature.to_owned(),
            reason,
        };
        if self.fps == 0 {
            return Err(spec_err("fps", "fps is 0, must be positive".to_owned()));
        }
        if self.chunks_size == 0 {
            return Err(spec_err(
                "chunks_size",
                "chunks_size is 0, must be positive".to_owned(),
            ));
        }
        let mut all = default_features();
        for (name, feature) in &self.features {
            if name.is_empty() {
                return Err(spec_err(name, "feature name is empty".to_owned()));
            }
            if let Some(default) = all.get(name) {
                if default != feature {
                    return Err(spec_err(
                        name,
                        format!(
                            "`{name}` is a default feature ({} {:?}); declared as {} {:?}",
                            default.dtype, default.shape, feature.dtype, feature.shape
                        ),
                    ));
                }
                continue;
            }
            match &feature.dtype {
                DType::Video => {
                    return Err(spec_err(
                        name,
                        "dtype video cannot be written by vigil (store frames as dtype image)"
                            .to_owned(),
                    ));
                }
                DType::Other(other) => {
                    return Err(spec_err(
                        name,
                        format!("dtype `{other}` cannot be written by vigil"),
                    ));
                }
                _ => {}
            }
            if feature.dtype != DType::Image {
                if feature.shape.contains(&0) {
                    return Err(spec_err(
                        name,
                        format!("shape {:?} has a zero dimension", feature.shape),
                    ));
                }
                if feature.values_per_frame().is_none() {
                    return Err(spec_err(
                        name,
                        format!("shape {:?} overflows", feature.shape),
                    ));
                }
                if i32::try_from(feature.shape.iter().copied().max().unwrap_or(1)).is_err() {
                    return Err(spec_err(
                        name,
                        format!("shape {:?} exceeds i32 list sizes", feature.shape),
                    ));
                }
            }
            all.insert(name.clone(), feature.clone());
        }
        Ok(all)
    }
}

/// `meta/info.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Info {
    /// `"v3.0"` or `"v2.1"` for datasets written by this crate (see [`Version`]).
    pub codebase_version: String,
    /// The robot, e.g. `"pusht"`; may be null in `LeRobot` datasets.
    #[serde(default)]
    pub robot_type: Option<String>,
    /// Number of episodes.
    #[serde(default)]
    pub total_episodes: usize,
    /// Number of frames over all episodes.
    #[serde(default)]
    pub total_frames: usize,
    /// Number of distinct tasks.
    #[serde(default)]
    pub total_tasks: usize,
    /// Number of video files (v2.1 only; 0 for vigil datasets; v3.0 has no such key).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub total_videos: Option<usize>,
    /// Number of chunk directories (v2.1 only; v3.0 has no such key).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub total_chunks: Option<usize>,
    /// Episodes per chunk (v2.1), or data files per chunk (v3.0).
    #[serde(default = "default_chunks_size")]
    pub chunks_size: usize,
    /// Frames per second (an integer-valued float such as `30.0` is accepted when reading).
    #[serde(deserialize_with = "deserialize_fps")]
    pub fps: u32,
    /// Named episode ranges, e.g. `{"train": "0:50"}`.
    #[serde(default)]
    pub splits: BTreeMap<String, String>,
    /// Template of the data file paths.
    #[serde(default = "default_data_path")]
    pub data_path: String,
    /// Template of the video file paths, or null.
    #[serde(default)]
    pub video_path: Option<String>,
    /// All features, defaults included.
    pub features: BTreeMap<String, FeatureSpec>,
    /// Any other keys, kept as read.
    #[serde(flatten)]
    pub extra: Map<String, Value>,
}

fn deserialize_fps<'de, D: Deserializer<'de>>(
    deserializer: D,
) -> std::result::Result<u32, D::Error> {
    let value = Value::deserialize(deserializer)?;
    value
        .as_u64()
        .and_then(|v| u32::try_from(v).ok())
        .or_else(|| {
            value
                .as_f64()
                .filter(|v| v.fract() == 0.0 && (0.0..=f64::from(u32::MAX)).contains(v))
                .map(|v| v as u32)
        })
        .ok_or_else(|| {
            serde::de::Error::custom(format!("fps must be a non-negative integer, got {value}"))
        })
}

fn default_chunks_size() -> usize {
    DEFAULT_CHUNKS_SIZE
}

fn default_data_path() -> String {
    DEFAULT_DATA_PATH.to_owned()
}

impl Info {
    /// The relative path of episode `episode_index`'s parquet file, from the `data_path` template and
    /// `chunks_size`; the error names the offending key and value.
    pub(crate) fn episode_data_path(
        &self,
        info_path: &std::path::Path,
        episode_index: usize,
    ) -> Result<String> {
        let invalid = |field: &str, value: String, reason: String| DataError::Invalid {
            path: info_path.to_owned(),
            field: format!("key `{field}`"),
            value,
            reason,
        };
        let chunk = episode_index
            .checked_div(self.chunks_size)
            .ok_or_else(|| invalid("chunks_size", "0".to_owned(), "must be positive".to_owned()))?;
        format_path_template(
            &self.data_path,
            &[("episode_chunk", chunk), ("episode_index", episode_index)],
        )
        .map_err(|reason| invalid("data_path", format!("{:?}", self.data_path), reason))
    }

    /// The layout version (from `codebase_version`); the error names the file, key and value.
    pub(crate) fn version(&self, info_path: &std::path::Path) -> Result<Version> {
        Version::from_codebase_version(&self.codebase_version).ok_or_else(|| DataError::Invalid {
            path: info_path.to_owned(),
            field: "key `codebase_version`".to_owned(),
            value: format!("{:?}", self.codebase_version),
            reason: "vigil reads LeRobot datasets of versions v2.0, v2.1 and v3.0".to_owned(),
        })
    }
}

/// Fills a Python format-string template such as `data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet`
/// or `data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet`.
///
/// Knows the placeholders named in `values`, each with an optional `:0Nd` / `:Nd` / `:d` spec; any other
/// placeholder is an error.
pub(crate) fn format_path_template(
    template: &str,
    values: &[(&str, usize)],
) -> std::result::Result<String, String> {
    let mut out = String::with_capacity(template.len() + 8);
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let after = &rest[open + 1..];
        let close = after
            .find('}')
            .ok_or_else(|| format!("unclosed `{{` at byte {open}"))?;
        let field = &after[..close];
        let (key, spec) = field.split_once(':').unwrap_or((field, ""));
        let Some(&(_, value)) = values.iter().find(|(name, _)| *name == key) else {
            return Err(format!("unknown placeholder `{{{key}}}`"));
        };
        let digits = spec.strip_suffix('d').unwrap_or(spec);
        let (zero, width) = match digits.strip_prefix('0') {
            Some(w) => (true, w),
            None => (false, digits),
        };
        let width: usize = if width.is_empty() {
            0
        } else {
            width
                .parse()
                .map_err(|_| format!("unsupported format spec `{spec}` for `{key}`"))?
        };
        if zero {
            let _ = write!(out, "{value:0width$}");
        } else {
            let _ = write!(out, "{value:width$}");
        }
        rest = &after[close + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// One line of `meta/episodes.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMeta {
    /// The episode's index, 0..N-1.
    pub episode_index: usize,
    /// The episode's task strings (one for vigil datasets).
    pub tasks: Vec<String>,
    /// Number of frames.
    pub length: usize,
    /// Whether the episode succeeded (vigil's field `success`; absent when unknown).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub success: Option<bool>,
    /// Any other per-episode fields (vigil: `variation`, `quality`, `seed`, `max_coverage`, ...).
    #[serde(flatten)]
    pub extra: Map<String, Value>,
}

/// Keys of an `episodes.jsonl` line that the writer fills itself.
pub(crate) const RESERVED_EPISODE_KEYS: [&str; 4] = ["episode_index", "tasks", "length", "success"];

/// One line of `meta/tasks.jsonl`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TaskMeta {
    /// The task's index, as in the `task_index` column.
    pub task_index: usize,
    /// The task's text.
    pub task: String,
}

/// The statistics of one feature over one episode, flattened in row-major order (one entry per element of
/// the per-frame shape).
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureStats {
    /// Per-element minimum.
    pub min: Vec<f64>,
    /// Per-element maximum.
    pub max: Vec<f64>,
    /// Per-element mean.
    pub mean: Vec<f64>,
    /// Per-element population standard deviation (numpy's `std`, `ddof=0`).
    pub std: Vec<f64>,
    /// Number of frames.
    pub count: u64,
    /// Per-element quantiles by `LeRobot`'s key (`q01`, `q10`, `q50`, `q90`, `q99`); vigil writes them in
    /// v3.0 datasets (exact, numpy's linear interpolation), `LeRobot` 0.4 from histograms. Empty when absent.
    pub quantiles: BTreeMap<String, Vec<f64>>,
}

impl FeatureStats {
    /// The JSON form: `{"min": [...], "max": [...], "mean": [...], "std": [...], "count": [n]}`, each array
    /// nested to `shape`.
    pub(crate) fn to_json(&self, shape: &[usize]) -> Value {
        let mut map = Map::new();
        map.insert("min".to_owned(), nest(&self.min, shape));
        map.insert("max".to_owned(), nest(&self.max, shape));
        map.insert("mean".to_owned(), nest(&self.mean, shape));
        map.insert("std".to_owned(), nest(&self.std, shape));
        map.insert("count".to_owned(), Value::from(vec![self.count]));
        for (key, values) in &self.quantiles {
            map.insert(key.clone(), nest(values, shape));
        }
        Value::Object(map)
    }

    /// Whether `key` names a quantile statistic (`q` and two or more digits, as `LeRobot`'s `q01`).
    pub(crate) fn is_quantile_key(key: &str) -> bool {
        key.strip_prefix('q')
            .is_some_and(|digits| digits.len() >= 2 && digits.bytes().all(|b| b.is_ascii_digit()))
    }

    /// Reads the JSON form leniently: any nesting is flattened, booleans count as 0/1 (numpy's min of a bool
    /// array is a bool) and null as NaN. `None` if a key is missing or holds something else.
    pub(crate) fn from_json(value: &Value) -> Option<Self> {
        let get = |key: &str| -> Option<Vec<f64>> {
            let mut out = Vec::new();
            flatten_numbers(value.get(key)?, &mut out).then_some(out)
        };
        let count = get("count")?;
        let count = match count.as_slice() {
            [c] if *c >= 0.0 && c.fract() == 0.0 => *c as u64,
            _ => return None,
        };
        let quantiles = value
            .as_object()?
            .keys()
            .filter(|key| Self::is_quantile_key(key))
            .filter_map(|key| Some((key.clone(), get(key)?)))
            .collect();
        Some(Self {
            min: get("min")?,
            max: get("max")?,
            mean: get("mean")?,
            std: get("std")?,
            count,
            quantiles,
        })
    }
}

fn flatten_numbers(value: &Value, out: &mut Vec<f64>) -> bool {
    match value {
        Value::Number(n) => {
            out.push(n.as_f64().unwrap_or(f64::NAN));
            true
        }
        Value::Bool(b) => {
            out.push(f64::from(u8::from(*b)));
            true
        }
        Value::Null => {
            out.push(f64::NAN);
            true
        }
        Value::Array(items) => items.iter().all(|item| flatten_numbers(item, out)),
        Value::String(_) | Value::Object(_) => false,
    }
}

/// Nests a flat row-major vector to `shape` (scalars and `[n]` give a flat array).
fn nest(values: &[f64], shape: &[usize]) -> Value {
    let number = |v: f64| serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number);
    match shape {
        [] | [_] => Value::Array(values.iter().map(|&v| number(v)).collect()),
        [_, inner @ ..] => {
            let stride = inner.iter().product::<usize>().max(1);
            Value::Array(
                values
                    .chunks(stride)
                    .map(|chunk| nest(chunk, inner))
                    .collect(),
            )
        }
    }
}

/// One line of `meta/episodes_stats.jsonl`.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeStats {
    /// The episode.
    pub episode_index: usize,
    /// Statistics by feature. Features whose statistics are not numeric arrays (e.g. absent for images
    /// written by vigil) are left out.
    pub stats: BTreeMap<String, FeatureStats>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dtype_round_trips_through_json_and_keeps_unknown_names() {
        for name in [
            "float32", "float64", "int64", "bool", "string", "image", "video", "int32",
        ] {
            let dtype: DType = serde_json::from_value(Value::from(name)).unwrap();
            assert_eq!(dtype.as_str(), name);
            assert_eq!(serde_json::to_value(&dtype).unwrap(), Value::from(name));
        }
        assert_eq!(DType::parse("uint8"), DType::Other("uint8".to_owned()));
    }

    #[test]
    fn feature_spec_keeps_extra_keys_and_writes_null_names() {
        let json = r#"{"dtype":"video","shape":[96,96,3],"names":["height","width","channel"],"info":{"video.fps":10}}"#;
        let spec: FeatureSpec = serde_json::from_str(json).unwrap();
        assert_eq!(spec.dtype, DType::Video);
        assert_eq!(spec.extra["info"]["video.fps"], 10);
        let plain = serde_json::to_value(FeatureSpec::new(DType::Float32, [2])).unwrap();
        assert_eq!(
            plain,
            serde_json::json!({"dtype": "float32", "shape": [2], "names": null})
        );
    }

    #[test]
    fn info_accepts_integer_valued_float_fps_only() {
        let info = |fps: &str| {
            serde_json::from_str::<Info>(&format!(
                r#"{{"codebase_version":"v2.1","fps":{fps},"features":{{}}}}"#
            ))
        };
        assert_eq!(info("30").unwrap().fps, 30);
        assert_eq!(info("30.0").unwrap().fps, 30);
        assert!(info("29.97").unwrap_err().to_string().contains("29.97"));
        assert!(info("-1").is_err());
        let defaults = info("10").unwrap();
        assert_eq!(
            (defaults.chunks_size, defaults.data_path.as_str()),
            (1000, DEFAULT_DATA_PATH)
        );
    }

    #[test]
    fn path_template_formats_like_python() {
        let v2 = |chunk, index| [("episode_chunk", chunk), ("episode_index", index)];
        assert_eq!(
            format_path_template(DEFAULT_DATA_PATH, &v2(1, 1234)).unwrap(),
            "data/chunk-001/episode_001234.parquet"
        );
        assert_eq!(
            format_path_template(
                "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
                &[("chunk_index", 2), ("file_index", 17)]
            )
            .unwrap(),
            "data/chunk-002/file-017.parquet"
        );
        assert_eq!(
            format_path_template("x/{episode_index}.p", &v2(0, 7)).unwrap(),
            "x/7.p"
        );
        assert_eq!(
            format_path_template("{episode_index:4d}", &v2(0, 7)).unwrap(),
            "   7"
        );
        assert!(
            format_path_template("{video_key}/x", &v2(0, 0))
                .unwrap_err()
                .contains("video_key")
        );
        assert!(format_path_template("{episode_index", &v2(0, 0)).is_err());
        assert!(format_path_template("{episode_index:0xd}", &v2(0, 0)).is_err());
    }

    #[test]
    fn stats_json_nests_to_shape_and_reads_back_leniently() {
        let stats = FeatureStats {
            min: vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0],
            max: vec![1.0; 6],
            mean: vec![0.5; 6],
            std: vec![0.0; 6],
            count: 4,
            quantiles: BTreeMap::new(),
        };
        let json = stats.to_json(&[3, 2]);
        assert_eq!(
            json["min"],
            serde_json::json!([[0.0, 1.0], [2.0, 3.0], [4.0, 5.0]])
        );
        assert_eq!(json["count"], serde_json::json!([4]));
        assert_eq!(FeatureStats::from_json(&json).unwrap(), stats);
        let bools = serde_json::json!({"min": [false], "max": [true], "mean": [0.25], "std": [0.5], "count": [4]});
        let parsed = FeatureStats::from_json(&bools).unwrap();
        assert_eq!(
            (parsed.min, parsed.max, parsed.count),
            (vec![0.0], vec![1.0], 4)
        );
        assert!(FeatureStats::from_json(&serde_json::json!({"min": [1]})).is_none());
    }

    #[test]
    fn spec_rejects_bad_features() {
        let bad = |f: FeatureSpec| {
            DatasetSpec::new(10, "r")
                .with_feature("x", f)
                .resolved_features()
        };
        assert!(bad(FeatureSpec::new(DType::Video, [1])).is_err());
        assert!(bad(FeatureSpec::new(DType::Float32, [2, 0])).is_err());
        assert!(bad(FeatureSpec::new(DType::Other("int32".into()), [1])).is_err());
        let clash = DatasetSpec::new(10, "r")
            .with_feature("timestamp", FeatureSpec::new(DType::Float64, [1]));
        assert!(
            clash
                .resolved_features()
                .unwrap_err()
                .to_string()
                .contains("timestamp")
        );
        let all = DatasetSpec::new(10, "r")
            .with_feature("action", FeatureSpec::new(DType::Float32, [2]))
            .resolved_features()
            .unwrap();
        assert_eq!(all.len(), 6);
        assert!(DatasetSpec::new(0, "r").resolved_features().is_err());
    }
}
