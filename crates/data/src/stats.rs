//! Per-episode feature statistics, as in `LeRobot`'s `meta/episodes_stats.jsonl`.

use crate::buffer::ColumnData;
use crate::spec::FeatureStats;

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
}
