//! Per-episode feature statistics, as in `LeRobot`'s `meta/episodes_stats.jsonl`.

use std::collections::BTreeMap;

use crate::buffer::ColumnData;
use crate::spec::{DType, FeatureSpec, FeatureStats};

/// `LeRobot`'s quantiles (`DEFAULT_QUANTILES`) and their keys.
pub(crate) const QUANTILES: [(&str, f64); 5] = [
    ("q01", 0.01),
    ("q10", 0.10),
    ("q50", 0.50),
    ("q90", 0.90),
    ("q99", 0.99),
];

/// As [`compute`], plus the per-element [`QUANTILES`] (numpy's `quantile` with linear interpolation).
pub(crate) fn compute_with_quantiles(data: &ColumnData, per_frame: usize) -> Option<FeatureStats> {
    let mut stats = compute(data, per_frame)?;
    let per_frame = per_frame.max(1);
    let value = |i: usize| -> f64 {
        match data {
            ColumnData::F32(v) => f64::from(v[i]),
            ColumnData::F64(v) => v[i],
            ColumnData::I64(v) => v[i] as f64,
            ColumnData::Bool(v) => f64::from(u8::from(v[i])),
            ColumnData::String(_) | ColumnData::Image(_) => f64::NAN,
        }
    };
    let frames = data.len() / per_frame;
    let mut quantiles: BTreeMap<String, Vec<f64>> = QUANTILES
        .iter()
        .map(|(key, _)| ((*key).to_owned(), Vec::with_capacity(per_frame)))
        .collect();
    let mut column = Vec::with_capacity(frames);
    for e in 0..per_frame {
        column.clear();
        column.extend((0..frames).map(|frame| value(frame * per_frame + e)));
        column.sort_by(f64::total_cmp);
        for (key, q) in QUANTILES {
            if let Some(out) = quantiles.get_mut(key) {
                out.push(quantile_sorted(&column, q));
            }
        }
    }
    stats.quantiles = quantiles;
    Some(stats)
}

/// The shape of a feature's statistics in a v3.0 dataset, as `LeRobot` 0.4 computes them: `[3, 1, 1]` (per
/// channel) for images, the last dimension for features of two or more dimensions (reduced over the frames
/// and the leading dimensions), the feature's shape otherwise.
pub(crate) fn stats_shape_v30(feature: &FeatureSpec) -> Vec<usize> {
    match feature.dtype {
        DType::Image | DType::Video => vec![3, 1, 1],
        _ if feature.shape.len() >= 2 => vec![feature.shape[feature.shape.len() - 1]],
        _ => feature.normalized_shape(),
    }
}

/// A v3.0 episode's statistics of one feature (see [`stats_shape_v30`]); `None` for strings, and for images
/// that are not 8-bit PNG.
pub(crate) fn compute_v30(data: &ColumnData, feature: &FeatureSpec) -> Option<FeatureStats> {
    if let ColumnData::Image(pngs) = data {
        return image_stats(pngs);
    }
    let per_frame = feature.values_per_frame().unwrap_or(1).max(1);
    let frames = data.len() / per_frame;
    let shape = stats_shape_v30(feature);
    let mut stats = compute_with_quantiles(data, shape.iter().product())?;
    stats.count = frames as u64;
    Some(stats)
}

/// Per-channel statistics of 8-bit images over every pixel of every frame, scaled to [0, 1] as `LeRobot`'s
/// (which samples frames; vigil uses all of them); count is the number of frames. Grey images count as
/// three equal channels; alpha is ignored.
fn image_stats(pngs: &[Vec<u8>]) -> Option<FeatureStats> {
    let mut histograms = [[0_u64; 256]; 3];
    for bytes in pngs {
        let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
        let mut reader = decoder.read_info().ok()?;
        let mut buf = vec![0; reader.output_buffer_size()];
        let frame = reader.next_frame(&mut buf).ok()?;
        let pixels = &buf[..frame.buffer_size()];
        let (channels, colour) = match frame.color_type {
            png::ColorType::Rgb => (3, true),
            png::ColorType::Rgba => (4, true),
            png::ColorType::Grayscale => (1, false),
            png::ColorType::GrayscaleAlpha => (2, false),
            png::ColorType::Indexed => return None,
        };
        for px in pixels.chunks_exact(channels) {
            for (c, histogram) in histograms.iter_mut().enumerate() {
                histogram[usize::from(if colour { px[c] } else { px[0] })] += 1;
            }
        }
    }
    let mut stats = FeatureStats {
        min: Vec::new(),
        max: Vec::new(),
        mean: Vec::new(),
        std: Vec::new(),
        count: pngs.len() as u64,
        quantiles: QUANTILES
            .iter()
            .map(|(key, _)| ((*key).to_owned(), Vec::new()))
            .collect(),
    };
    for histogram in &histograms {
        let n: u64 = histogram.iter().sum();
        if n == 0 {
            return None;
        }
        let value = |i: usize| i as f64 / 255.0;
        let mean = histogram
            .iter()
            .enumerate()
            .map(|(i, &c)| value(i) * c as f64)
            .sum::<f64>()
            / n as f64;
        let var = histogram
            .iter()
            .enumerate()
            .map(|(i, &c)| (value(i) - mean).powi(2) * c as f64)
            .sum::<f64>()
            / n as f64;
        stats
            .min
            .push(value(histogram.iter().position(|&c| c > 0)?));
        stats
            .max
            .push(value(histogram.iter().rposition(|&c| c > 0)?));
        stats.mean.push(mean);
        stats.std.push(var.sqrt());
        // The k-th smallest pixel value, from the cumulative counts.
        let kth = |k: u64| -> f64 {
            let mut seen = 0;
            for (i, &c) in histogram.iter().enumerate() {
                seen += c;
                if seen > k {
                    return value(i);
                }
            }
            1.0
        };
        for (key, q) in QUANTILES {
            let pos = q * (n - 1) as f64;
            let (lo, hi) = (pos.floor(), pos.ceil());
            let v = kth(lo as u64) + (kth(hi as u64) - kth(lo as u64)) * (pos - lo);
            if let Some(out) = stats.quantiles.get_mut(key) {
                out.push(v);
            }
        }
    }
    Some(stats)
}

/// numpy's `quantile(values, q)` (method `linear`) of sorted values; NaN if empty.
fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        n => {
            let pos = q * (n - 1) as f64;
            let lo = pos.floor() as usize;
            let hi = pos.ceil() as usize;
            sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
        }
    }
}

/// Statistics over several episodes from theirs, as `LeRobot`'s `aggregate_feature_stats`: min of mins, max
/// of maxes, count-weighted mean, the pooled (parallel-algorithm) std, and count-weighted quantiles (kept only
/// when every episode has them). `None` for no episodes or episodes of different element counts.
pub(crate) fn aggregate(parts: &[&FeatureStats]) -> Option<FeatureStats> {
    let first = parts.first()?;
    let n = first.mean.len();
    if parts
        .iter()
        .any(|p| p.mean.len() != n || p.min.len() != n || p.max.len() != n || p.std.len() != n)
    {
        return None;
    }
    let total: u64 = parts.iter().map(|p| p.count).sum();
    let weight = |p: &FeatureStats| p.count as f64 / total.max(1) as f64;
    let mut mean = vec![0.0; n];
    for p in parts {
        for (m, v) in mean.iter_mut().zip(&p.mean) {
            *m += v * weight(p);
        }
    }
    let mut var = vec![0.0; n];
    for p in parts {
        for e in 0..n {
            let d = p.mean[e] - mean[e];
            var[e] += (p.std[e] * p.std[e] + d * d) * weight(p);
        }
    }
    let fold = |init: f64, pick: fn(&FeatureStats) -> &Vec<f64>, f: fn(f64, f64) -> f64| {
        (0..n)
            .map(|e| parts.iter().map(|p| pick(p)[e]).fold(init, f))
            .collect::<Vec<f64>>()
    };
    let mut quantiles = BTreeMap::new();
    for key in first.quantiles.keys() {
        let Some(all) = parts
            .iter()
            .map(|p| p.quantiles.get(key).filter(|v| v.len() == n))
            .collect::<Option<Vec<_>>>()
        else {
            continue;
        };
        let mut out = vec![0.0; n];
        for (p, values) in parts.iter().zip(all) {
            for (o, v) in out.iter_mut().zip(values) {
                *o += v * weight(p);
            }
        }
        quantiles.insert(key.clone(), out);
    }
    Some(FeatureStats {
        min: fold(f64::INFINITY, |p| &p.min, f64::min),
        max: fold(f64::NEG_INFINITY, |p| &p.max, f64::max),
        mean,
        std: var.into_iter().map(f64::sqrt).collect(),
        count: total,
        quantiles,
    })
}

/// Per-element min/max/mean/std over the frames of one episode (computed in f64; std is the population std,
/// as numpy's default). Booleans count as 0/1. `None` for strings and images, whose statistics `LeRobot`
/// computes from decoded pixels (vigil does not decode PNG).
pub(crate) fn compute(data: &ColumnData, per_frame: usize) -> Option<FeatureStats> {
    match data {
        ColumnData::F32(v) => Some(from_fn(v.len(), per_frame, |i| f64::from(v[i]))),
        ColumnData::F64(v) => Some(from_fn(v.len(), per_frame, |i| v[i])),
        ColumnData::I64(v) => Some(from_fn(v.len(), per_frame, |i| v[i] as f64)),
        ColumnData::Bool(v) => Some(from_fn(v.len(), per_frame, |i| f64::from(u8::from(v[i])))),
        ColumnData::String(_) | ColumnData::Image(_) => None,
    }
}

fn from_fn(len: usize, per_frame: usize, value: impl Fn(usize) -> f64) -> FeatureStats {
    let per_frame = per_frame.max(1);
    let frames = len / per_frame;
    let mut min = vec![f64::INFINITY; per_frame];
    let mut max = vec![f64::NEG_INFINITY; per_frame];
    let mut sum = vec![0.0; per_frame];
    for frame in 0..frames {
        for e in 0..per_frame {
            let v = value(frame * per_frame + e);
            min[e] = min[e].min(v);
            max[e] = max[e].max(v);
            sum[e] += v;
        }
    }
    let n = frames.max(1) as f64;
    let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
    let mut sq = vec![0.0; per_frame];
    for frame in 0..frames {
        for e in 0..per_frame {
            let d = value(frame * per_frame + e) - mean[e];
            sq[e] += d * d;
        }
    }
    let std = sq.iter().map(|s| (s / n).sqrt()).collect();
    if frames == 0 {
        min.fill(f64::NAN);
        max.fill(f64::NAN);
    }
    FeatureStats {
        min,
        max,
        mean,
        std,
        count: frames as u64,
        quantiles: BTreeMap::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn per_element_stats_match_numpy() {
        // np.array([[1, 10], [2, 20], [3, 60]]): min [1, 10], max [3, 60], mean [2, 30], std [0.8165, 21.602]
        let stats = compute(&ColumnData::F32(vec![1.0, 10.0, 2.0, 20.0, 3.0, 60.0]), 2).unwrap();
        assert_eq!(stats.min, vec![1.0, 10.0]);
        assert_eq!(stats.max, vec![3.0, 60.0]);
        assert_eq!(stats.mean, vec![2.0, 30.0]);
        assert!((stats.std[0] - (2.0_f64 / 3.0).sqrt()).abs() < 1e-12);
        assert!((stats.std[1] - (1400.0_f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(stats.count, 3);
        let bools = compute(&ColumnData::Bool(vec![false, true, false, false]), 1).unwrap();
        assert_eq!(
            (bools.min[0], bools.max[0], bools.mean[0]),
            (0.0, 1.0, 0.25)
        );
        assert!(compute(&ColumnData::String(vec!["a".into()]), 1).is_none());
    }

    #[test]
    fn quantiles_match_numpy_linear_interpolation() {
        // np.quantile([4, 1, 3, 2, 10], [0.01, 0.1, 0.5, 0.9, 0.99]) = [1.04, 1.4, 3.0, 7.6, 9.76]
        let data = ColumnData::F64(vec![4.0, 1.0, 3.0, 2.0, 10.0]);
        let stats = compute_with_quantiles(&data, 1).unwrap();
        let expected = [
            ("q01", 1.04),
            ("q10", 1.4),
            ("q50", 3.0),
            ("q90", 7.6),
            ("q99", 9.76),
        ];
        for (key, want) in expected {
            assert!((stats.quantiles[key][0] - want).abs() < 1e-12, "{key}");
        }
    }

    #[test]
    fn v30_stats_of_nd_features_and_images_follow_lerobot() {
        // A (2, 2) feature over 2 frames: statistics per last-dimension element, count = frames.
        let feature = FeatureSpec::new(DType::Float32, [2, 2]);
        let data = ColumnData::F32(vec![0.0, 10.0, 1.0, 11.0, 2.0, 12.0, 3.0, 13.0]);
        let stats = compute_v30(&data, &feature).unwrap();
        assert_eq!(
            (stats.min.clone(), stats.max.clone(), stats.count),
            (vec![0.0, 10.0], vec![3.0, 13.0], 2)
        );
        assert_eq!(stats.mean, vec![1.5, 11.5]);
        assert_eq!(stats_shape_v30(&feature), vec![2]);
        assert_eq!(
            stats_shape_v30(&FeatureSpec::new(DType::Image, [4, 4, 3])),
            vec![3, 1, 1]
        );
    }

    #[test]
    fn aggregate_pools_like_lerobot() {
        // Two episodes [1, 2] and [3, 4, 5, 6]: pooled over [1..6] mean 3.5, population std sqrt(35/12).
        let a = compute_with_quantiles(&ColumnData::F32(vec![1.0, 2.0]), 1).unwrap();
        let b = compute_with_quantiles(&ColumnData::F32(vec![3.0, 4.0, 5.0, 6.0]), 1).unwrap();
        let all = aggregate(&[&a, &b]).unwrap();
        assert_eq!((all.min[0], all.max[0], all.count), (1.0, 6.0, 6));
        assert!((all.mean[0] - 3.5).abs() < 1e-12);
        assert!((all.std[0] - (35.0_f64 / 12.0).sqrt()).abs() < 1e-12);
        // Count-weighted median of the medians: (1.5 * 2 + 4.5 * 4) / 6 = 3.5.
        assert!((all.quantiles["q50"][0] - 3.5).abs() < 1e-12);
        let wide = compute(&ColumnData::F32(vec![1.0, 2.0]), 2).unwrap();
        assert!(aggregate(&[&a, &wide]).is_none());
        assert!(aggregate(&[]).is_none());
    }
}
