//! Named parameter sets: storage in compute layout, PyTorch layout on disk (safetensors).
//!
//! Each parameter has a PyTorch name and shape (what the checkpoint file holds, so that it loads into
//! the reference PyTorch module) and a compute layout chosen for the channels-last kernels of
//! [`crate::ops`]:
//! - `Linear` weight, PyTorch `[out, in]`, stored `[in, out]` (so `y = x W`);
//! - `Conv` weight, PyTorch `[out, in, k]`, stored `[k * in, out]` (rows in im2col order);
//! - `ConvTranspose` weight, PyTorch `[in, out, k]`, stored `[in, k * out]`;
//! - `Plain`: biases and norm parameters, same in both.

use std::collections::HashMap;
use std::path::Path;

use rand::Rng as _;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::NnError;

/// How a parameter's PyTorch layout maps to its compute layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// `[out, in]` <-> `[in, out]`.
    Linear,
    /// `[out, in, k]` <-> `[k * in, out]`.
    Conv,
    /// `[in, out, k]` <-> `[in, k * out]`.
    ConvTranspose,
    /// Unchanged.
    Plain,
}

/// How a parameter is initialised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Init {
    /// `U(-1/sqrt(fan_in), 1/sqrt(fan_in))` (PyTorch's default for linear and convolution layers).
    Uniform {
        /// The fan-in.
        fan_in: usize,
    },
    /// A constant.
    Const(f32),
}

/// One named parameter.
#[derive(Debug, Clone)]
pub struct Param {
    /// PyTorch name, e.g. `down_modules.0.0.blocks.0.block.0.weight`.
    pub name: String,
    /// PyTorch shape.
    pub torch_shape: Vec<usize>,
    /// Compute layout.
    pub layout: Layout,
    /// Initialiser.
    pub init: Init,
    /// Values in compute layout.
    pub data: Vec<f32>,
}

/// An ordered set of parameters; layers refer to them by index.
#[derive(Debug, Clone, Default)]
pub struct ParamSet {
    params: Vec<Param>,
}

impl ParamSet {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }

    /// Registers a parameter (zero-filled until [`Self::init`]) and returns its index.
    pub fn add(
        &mut self,
        name: String,
        torch_shape: Vec<usize>,
        layout: Layout,
        init: Init,
    ) -> usize {
        let n = torch_shape.iter().product();
        self.params.push(Param {
            name,
            torch_shape,
            layout,
            init,
            data: vec![0.0; n],
        });
        self.params.len() - 1
    }

    /// Number of parameter tensors.
    pub fn len(&self) -> usize {
        self.params.len()
    }

    /// True when there are none.
    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// Total number of scalars.
    pub fn num_scalars(&self) -> usize {
        self.params.iter().map(|p| p.data.len()).sum()
    }

    /// The parameters in registration order.
    pub fn params(&self) -> &[Param] {
        &self.params
    }

    /// Values of parameter `i` (compute layout).
    pub fn get(&self, i: usize) -> &[f32] {
        &self.params[i].data
    }

    /// Mutable values of parameter `i`.
    pub fn get_mut(&mut self, i: usize) -> &mut [f32] {
        &mut self.params[i].data
    }

    /// Mutable values of every parameter, in registration order.
    pub fn values_mut(&mut self) -> impl Iterator<Item = &mut [f32]> {
        self.params.iter_mut().map(|p| p.data.as_mut_slice())
    }

    /// Zero-filled buffers shaped like every parameter (for gradients, optimiser moments).
    pub fn zeros_like(&self) -> Vec<Vec<f32>> {
        self.params
            .iter()
            .map(|p| vec![0.0; p.data.len()])
            .collect()
    }

    /// All values, flattened in order (for tests and EMA copies).
    pub fn flat(&self) -> Vec<Vec<f32>> {
        self.params.iter().map(|p| p.data.clone()).collect()
    }

    /// Replaces all values (shapes must match; used to swap in EMA weights).
    ///
    /// # Errors
    /// [`NnError::Shape`] if the buffers do not match the parameters.
    pub fn set_flat(&mut self, values: &[Vec<f32>]) -> Result<(), NnError> {
        if values.len() != self.params.len() {
            return Err(NnError::Shape {
                what: "parameter list".into(),
                expected: vec![self.params.len()],
                actual: vec![values.len()],
            });
        }
        for (p, v) in self.params.iter_mut().zip(values) {
            if v.len() != p.data.len() {
                return Err(NnError::Shape {
                    what: p.name.clone(),
                    expected: vec![p.data.len()],
                    actual: vec![v.len()],
                });
            }
            p.data.copy_from_slice(v);
        }
        Ok(())
    }

    /// Initialises every parameter from `seed`: parameter `i` draws from its own stream
    /// `derive_seed(seed, i)`, so the result does not depend on anything but the seed and the shape.
    pub fn init(&mut self, seed: u64) {
        for (i, p) in self.params.iter_mut().enumerate() {
            match p.init {
                Init::Const(v) => p.data.fill(v),
                Init::Uniform { fan_in } => {
                    let bound = 1.0 / (fan_in.max(1) as f64).sqrt();
                    let mut rng =
                        vigil_core::rng::seeded(vigil_core::rng::derive_seed(seed, i as u64));
                    let torch: Vec<f32> = (0..p.data.len())
                        .map(|_| rng.random_range(-bound..bound) as f32)
                        .collect();
                    p.data = to_compute(p.layout, &p.torch_shape, &torch);
                }
            }
        }
    }

    /// Parameter `i` in PyTorch layout.
    pub fn torch_values(&self, i: usize) -> Vec<f32> {
        let p = &self.params[i];
        to_torch(p.layout, &p.torch_shape, &p.data)
    }

    /// Writes `values` (shaped like the parameters, compute layout, e.g. gradients from
    /// [`Self::zeros_like`]) into `out` as one flat vector: the tensors in set order, each in PyTorch
    /// layout, row-major (what `torch.cat([t.flatten() for t in model.parameters()])` gives when the
    /// module registers its parameters in this order).
    ///
    /// # Panics
    /// If `values` is not shaped like the set or `out` is not [`Self::num_scalars`] long (a
    /// programming error).
    pub fn flatten_torch(&self, values: &[Vec<f32>], out: &mut [f32]) {
        assert_eq!(values.len(), self.params.len(), "one buffer per parameter");
        assert_eq!(out.len(), self.num_scalars(), "flat output length");
        let mut at = 0;
        for (p, v) in self.params.iter().zip(values) {
            let n = p.data.len();
            assert_eq!(v.len(), n, "buffer of {}", p.name);
            out[at..at + n].copy_from_slice(&to_torch(p.layout, &p.torch_shape, v));
            at += n;
        }
    }

    /// The tensors in PyTorch layout, keyed by name, with a prefix (e.g. `ema.`).
    pub fn torch_tensors(&self, prefix: &str) -> Vec<(String, Vec<usize>, Vec<f32>)> {
        (0..self.params.len())
            .map(|i| {
                let p = &self.params[i];
                (
                    format!("{prefix}{}", p.name),
                    p.torch_shape.clone(),
                    self.torch_values(i),
                )
            })
            .collect()
    }

    /// Loads values (PyTorch layout) by name with `prefix` from a map of loaded tensors.
    ///
    /// # Errors
    /// [`NnError::MissingTensor`] or [`NnError::Shape`] naming the file and tensor.
    pub fn load_from(
        &mut self,
        tensors: &HashMap<String, (Vec<usize>, Vec<f32>)>,
        prefix: &str,
        file: &Path,
    ) -> Result<(), NnError> {
        for p in &mut self.params {
            let key = format!("{prefix}{}", p.name);
            let (shape, values) = tensors.get(&key).ok_or_else(|| NnError::MissingTensor {
                file: file.to_path_buf(),
                name: key.clone(),
            })?;
            if shape != &p.torch_shape {
                return Err(NnError::Shape {
                    what: format!("{} in {}", key, file.display()),
                    expected: p.torch_shape.clone(),
                    actual: shape.clone(),
                });
            }
            p.data = to_compute(p.layout, &p.torch_shape, values);
        }
        Ok(())
    }
}

fn to_compute(layout: Layout, shape: &[usize], torch: &[f32]) -> Vec<f32> {
    let mut out = vec![0f32; torch.len()];
    match layout {
        Layout::Plain => out.copy_from_slice(torch),
        Layout::Linear => {
            let (o, i) = (shape[0], shape[1]);
            for a in 0..o {
                for b in 0..i {
                    out[b * o + a] = torch[a * i + b];
                }
            }
        }
        Layout::Conv => {
            let (o, i, k) = (shape[0], shape[1], shape[2]);
            for a in 0..o {
                for c in 0..i {
                    for j in 0..k {
                        out[(j * i + c) * o + a] = torch[(a * i + c) * k + j];
                    }
                }
            }
        }
        Layout::ConvTranspose => {
            let (i, o, k) = (shape[0], shape[1], shape[2]);
            for c in 0..i {
                for a in 0..o {
                    for j in 0..k {
                        out[c * k * o + j * o + a] = torch[(c * o + a) * k + j];
                    }
                }
            }
        }
    }
    out
}

fn to_torch(layout: Layout, shape: &[usize], compute: &[f32]) -> Vec<f32> {
    let mut out = vec![0f32; compute.len()];
    match layout {
        Layout::Plain => out.copy_from_slice(compute),
        Layout::Linear => {
            let (o, i) = (shape[0], shape[1]);
            for a in 0..o {
                for b in 0..i {
                    out[a * i + b] = compute[b * o + a];
                }
            }
        }
        Layout::Conv => {
            let (o, i, k) = (shape[0], shape[1], shape[2]);
            for a in 0..o {
                for c in 0..i {
                    for j in 0..k {
                        out[(a * i + c) * k + j] = compute[(j * i + c) * o + a];
                    }
                }
            }
        }
        Layout::ConvTranspose => {
            let (i, o, k) = (shape[0], shape[1], shape[2]);
            for c in 0..i {
                for a in 0..o {
                    for j in 0..k {
                        out[(c * o + a) * k + j] = compute[c * k * o + j * o + a];
                    }
                }
            }
        }
    }
    out
}

/// Writes named f32 tensors to a safetensors file atomically (temporary file in the same directory,
/// then rename), with string metadata.
///
/// # Errors
/// [`NnError::Io`] naming the path.
#[allow(clippy::implicit_hasher)]
pub fn write_safetensors(
    path: &Path,
    tensors: &[(String, Vec<usize>, Vec<f32>)],
    metadata: Option<HashMap<String, String>>,
) -> Result<(), NnError> {
    let bytes: Vec<Vec<u8>> = tensors
        .iter()
        .map(|(_, _, v)| v.iter().flat_map(|x| x.to_le_bytes()).collect())
        .collect();
    let views = tensors
        .iter()
        .zip(&bytes)
        .map(|((name, shape, _), b)| {
            TensorView::new(Dtype::F32, shape.clone(), b)
                .map(|view| (name.clone(), view))
                .map_err(|e| NnError::Safetensors {
                    path: path.to_path_buf(),
                    message: e.to_string(),
                })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let data =
        safetensors::tensor::serialize(views, metadata).map_err(|e| NnError::Safetensors {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    crate::write_atomic(path, &canonical_safetensors(data))
}

/// The same safetensors bytes with the JSON header's keys sorted. `safetensors::serialize` writes the
/// metadata map in a `HashMap`'s order, so two writes of the same tensors and metadata can differ in
/// their bytes; this makes them equal (resumed runs and merged shards are compared byte for byte). The
/// header keeps its length (the same JSON, reordered) and the data is untouched; bytes that do not parse
/// as a safetensors header come back unchanged.
pub fn canonical_safetensors(bytes: Vec<u8>) -> Vec<u8> {
    fn sorted(v: serde_json::Value) -> serde_json::Value {
        match v {
            serde_json::Value::Object(map) => {
                let mut entries: Vec<_> = map.into_iter().collect();
                entries.sort_by(|a, b| a.0.cmp(&b.0));
                serde_json::Value::Object(
                    entries.into_iter().map(|(k, v)| (k, sorted(v))).collect(),
                )
            }
            serde_json::Value::Array(a) => {
                serde_json::Value::Array(a.into_iter().map(sorted).collect())
            }
            other => other,
        }
    }
    let Some(n) = bytes
        .get(..8)
        .and_then(|b| usize::try_from(u64::from_le_bytes(b.try_into().ok()?)).ok())
    else {
        return bytes;
    };
    let Some(header) = bytes.get(8..8 + n) else {
        return bytes;
    };
    let Ok(value) = serde_json::from_slice::<serde_json::Value>(header) else {
        return bytes;
    };
    let Ok(mut text) = serde_json::to_vec(&sorted(value)) else {
        return bytes;
    };
    if text.len() > n {
        return bytes;
    }
    text.resize(n, b' ');
    let mut out = bytes;
    out[8..8 + n].copy_from_slice(&text);
    out
}

/// Reads every f32 tensor of a safetensors file: name -> (shape, values), plus its metadata.
///
/// # Errors
/// [`NnError::Io`] or [`NnError::Safetensors`] naming the path (and the tensor, for a non-f32 one).
#[allow(clippy::type_complexity)]
pub fn read_safetensors(
    path: &Path,
) -> Result<
    (
        HashMap<String, (Vec<usize>, Vec<f32>)>,
        HashMap<String, String>,
    ),
    NnError,
> {
    let bytes = std::fs::read(path).map_err(|source| NnError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |message: String| NnError::Safetensors {
        path: path.to_path_buf(),
        message,
    };
    let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let metadata = meta.metadata().clone().unwrap_or_default();
    let st = SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
    let mut out = HashMap::new();
    for (name, view) in st.tensors() {
        if view.dtype() != Dtype::F32 {
            return Err(bad(format!(
                "tensor {name} has dtype {:?}, expected F32",
                view.dtype()
            )));
        }
        let values: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        out.insert(name, (view.shape().to_vec(), values));
    }
    Ok((out, metadata))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_round_trip() {
        for (layout, shape) in [
            (Layout::Linear, vec![3, 4]),
            (Layout::Conv, vec![3, 2, 5]),
            (Layout::ConvTranspose, vec![2, 3, 4]),
            (Layout::Plain, vec![6]),
        ] {
            let n: usize = shape.iter().product();
            let torch: Vec<f32> = (0..n).map(|i| i as f32).collect();
            let c = to_compute(layout, &shape, &torch);
            assert_eq!(to_torch(layout, &shape, &c), torch, "{layout:?}");
        }
        // Conv: compute[(j * in + c) * out + o] = torch[o, c, j]
        let torch: Vec<f32> = (0..3 * 2 * 5).map(|i| i as f32).collect();
        let c = to_compute(Layout::Conv, &[3, 2, 5], &torch);
        assert_eq!(c[(4 * 2 + 1) * 3 + 2], torch[(2 * 2 + 1) * 5 + 4]);
    }

    #[test]
    fn writes_of_the_same_metadata_have_the_same_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let tensors = vec![("w".to_owned(), vec![2], vec![1.0f32, 2.0])];
        let meta = || -> HashMap<String, String> {
            (0..16)
                .map(|i| (format!("key{i}"), format!("value {i}")))
                .collect()
        };
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        let bytes: Vec<Vec<u8>> = [&a, &b]
            .iter()
            .map(|p| {
                write_safetensors(p, &tensors, Some(meta())).unwrap();
                std::fs::read(p).unwrap()
            })
            .collect();
        assert_eq!(bytes[0], bytes[1]);
        let (back, m) = read_safetensors(&a).unwrap();
        assert_eq!(back["w"].1, vec![1.0, 2.0]);
        assert_eq!(m, meta());
        // Not a safetensors file: unchanged.
        assert_eq!(canonical_safetensors(vec![1, 2, 3]), vec![1, 2, 3]);
    }

    #[test]
    fn safetensors_round_trip_and_errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.safetensors");
        let tensors = vec![("a.weight".to_string(), vec![2, 2], vec![1.0, 2.0, 3.0, 4.0])];
        let meta = HashMap::from([("k".to_string(), "v".to_string())]);
        write_safetensors(&path, &tensors, Some(meta)).unwrap();
        let (read, meta) = read_safetensors(&path).unwrap();
        assert_eq!(read["a.weight"], (vec![2, 2], vec![1.0, 2.0, 3.0, 4.0]));
        assert_eq!(meta["k"], "v");
        let mut set = ParamSet::new();
        set.add(
            "b.weight".into(),
            vec![2, 2],
            Layout::Plain,
            Init::Const(0.0),
        );
        let err = set.load_from(&read, "", &path).unwrap_err().to_string();
        assert!(
            err.contains("b.weight") && err.contains("w.safetensors"),
            "{err}"
        );
        std::fs::write(&path, b"garbage").unwrap();
        let err = read_safetensors(&path).unwrap_err().to_string();
        assert!(err.contains("w.safetensors"), "{err}");
    }
}
