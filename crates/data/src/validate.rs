//! [`validate`]: checks a dataset completely and lists every problem found.

use std::fmt;
use std::path::{Path, PathBuf};

use crate::buffer::ColumnData;
use crate::error::{DataError, Result, element_label};
use crate::reader::{
    Episode, check_root, load_episode, read_json, read_jsonl, read_stats, v21_locations,
};
use crate::spec::{DEFAULT_FEATURES, DType, EpisodeMeta, Info, TaskMeta, Version};
use crate::v30;
use crate::{EPISODES_PATH, INFO_PATH, STATS_PATH, TASKS_PATH};

/// `LeRobot`'s tolerance when checking that timestamps advance by `1 / fps` (`tolerance_s`).
const TIMESTAMP_TOLERANCE_S: f64 = 1e-4;

/// The outcome of [`validate`]: every problem found, each naming its file, field and offending value.
#[derive(Debug)]
pub struct ValidationReport {
    root: PathBuf,
    problems: Vec<DataError>,
    episodes_checked: usize,
    frames_checked: usize,
}

impl ValidationReport {
    /// The dataset directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The problems, in the order found (meta files first, then episode by episode).
    pub fn problems(&self) -> &[DataError] {
        &self.problems
    }

    /// Whether no problem was found.
    pub fn is_valid(&self) -> bool {
        self.problems.is_empty()
    }

    /// Episodes whose data file was read.
    pub fn episodes_checked(&self) -> usize {
        self.episodes_checked
    }

    /// Frames in the data files read.
    pub fn frames_checked(&self) -> usize {
        self.frames_checked
    }
}

impl fmt::Display for ValidationReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.problems.is_empty() {
            return write!(
                f,
                "{}: valid ({} episodes, {} frames)",
                self.root.display(),
                self.episodes_checked,
                self.frames_checked
            );
        }
        writeln!(
            f,
            "{}: {} problem(s)",
            self.root.display(),
            self.problems.len()
        )?;
        for problem in &self.problems {
            writeln!(f, "  {}", vigil_core::ErrorChain(problem))?;
        }
        Ok(())
    }
}

/// Checks the dataset at `dir` and reports every problem: missing meta files; unparsable JSON; a wrong
/// `codebase_version`; totals of `meta/info.json` that do not match; episode or task indices that are not
/// `0..N-1`; missing, truncated or non-parquet data files; columns missing or of the wrong arrow type, list
/// length or row count; nulls; `episode_index`, `frame_index`, `index` or `task_index` values that disagree
/// with the metadata; timestamps that do not advance by `1 / fps`; NaN or infinite values in any float
/// feature.
///
/// # Errors
/// Only if `dir` is not a directory ([`DataError::NotFinished`] if it was never finished); everything about
/// its content is a problem in the report.
pub fn validate(dir: impl AsRef<Path>) -> Result<ValidationReport> {
    let root = dir.as_ref().to_owned();
    check_root(&root)?;
    let mut problems = Vec::new();

    let info_path = root.join(INFO_PATH);
    let info: Option<Info> = read_json(&info_path).map_err(|e| problems.push(e)).ok();
    // A version other than v2.1 / v3.0 is a problem (v2.0 too: its statistics file differs, though
    // `Dataset::open` reads it); the rest is then checked as v2.1, the layout of older datasets.
    let version = info.as_ref().and_then(|info| {
        match Version::from_codebase_version(&info.codebase_version) {
            Some(v) if v.as_str() == info.codebase_version => Some(v),
            _ => {
                problems.push(DataError::Invalid {
                    path: info_path.clone(),
                    field: "key `codebase_version`".to_owned(),
                    value: format!("{:?}", info.codebase_version),
                    reason: "vigil validates the LeRobot layouts v2.1 and v3.0".to_owned(),
                });
                None
            }
        }
    });
    if let (Some(Version::V3_0), Some(info)) = (version, info.as_ref()) {
        return Ok(validate_v30(root, info, problems));
    }
    let episodes_path = root.join(EPISODES_PATH);
    let episodes: Option<Vec<EpisodeMeta>> = read_jsonl(&episodes_path)
        .map_err(|e| problems.push(e))
        .ok();
    let tasks_path = root.join(TASKS_PATH);
    let tasks: Option<Vec<TaskMeta>> = read_jsonl(&tasks_path).map_err(|e| problems.push(e)).ok();
    let stats_path = root.join(STATS_PATH);
    let stats = read_stats(&stats_path).map_err(|e| problems.push(e)).ok();

    let inconsistent =
        |path: &Path, field: String, found: &dyn fmt::Display, expected: &dyn fmt::Display| {
            DataError::Inconsistent {
                path: path.to_owned(),
                field,
                found: found.to_string(),
                expected: expected.to_string(),
            }
        };

    if let Some(episodes) = &episodes {
        for (i, episode) in episodes.iter().enumerate() {
            if episode.episode_index != i {
                problems.push(inconsistent(
                    &episodes_path,
                    format!("line {} key `episode_index`", i + 1),
                    &episode.episode_index,
                    &i,
                ));
            }
            if let Some(tasks) = &tasks {
                for task in &episode.tasks {
                    if !tasks.iter().any(|t| t.task == *task) {
                        problems.push(DataError::Invalid {
                            path: episodes_path.clone(),
                            field: format!("line {} key `tasks`", i + 1),
                            value: format!("{task:?}"),
                            reason: "task is not in meta/tasks.jsonl".to_owned(),
                        });
                    }
                }
            }
        }
    }
    if let Some(tasks) = &tasks {
        check_task_indices(&tasks_path, tasks, "line", &mut problems);
    }
    if let (Some(stats), Some(episodes)) = (&stats, &episodes) {
        if stats.len() != episodes.len() {
            problems.push(inconsistent(
                &stats_path,
                "number of lines".to_owned(),
                &stats.len(),
                &format!("{} (one per episode)", episodes.len()),
            ));
        }
        for (i, line) in stats.iter().enumerate() {
            if line.episode_index != i {
                problems.push(inconsistent(
                    &stats_path,
                    format!("line {} key `episode_index`", i + 1),
                    &line.episode_index,
                    &i,
                ));
            }
        }
    }

    let mut report = ValidationReport {
        root,
        problems,
        episodes_checked: 0,
        frames_checked: 0,
    };
    let Some(info) = info else {
        return Ok(report);
    };
    check_info(
        &report.root,
        &info,
        episodes.as_deref(),
        tasks.as_deref(),
        Version::V2_1,
        &mut report.problems,
    );
    let Some(episodes) = episodes.filter(|_| info.chunks_size > 0) else {
        // Without the episode list (or with chunks_size 0) the data files cannot be located.
        return Ok(report);
    };
    let locations = match v21_locations(&info, &report.root.join(INFO_PATH), episodes.len()) {
        Ok(locations) => locations,
        Err(e) => {
            report.problems.push(e);
            return Ok(report);
        }
    };
    check_episodes(&mut report, &info, &episodes, &locations, tasks.as_deref());
    Ok(report)
}

/// The v3.0 checks: the episode table (order, row ranges, tasks), `meta/tasks.parquet`, `meta/stats.json`,
/// the totals of `meta/info.json`, every data file's row count, then every episode's rows as in v2.1.
fn validate_v30(root: PathBuf, info: &Info, mut problems: Vec<DataError>) -> ValidationReport {
    let info_path = root.join(INFO_PATH);
    let table = v30::read_episode_table(&root, info, &info_path)
        .map_err(|e| problems.push(e))
        .ok();
    let tasks_path = root.join(v30::TASKS_PARQUET_PATH);
    let tasks = v30::read_tasks(&tasks_path)
        .map_err(|e| problems.push(e))
        .ok();
    if let Err(e) = v30::read_dataset_stats(&root.join(v30::STATS_JSON_PATH)) {
        problems.push(e);
    }
    if let Some(tasks) = &tasks {
        check_task_indices(&tasks_path, tasks, "row", &mut problems);
    }
    if let Some(table) = &table {
        let mut next_row = 0_usize;
        for (i, episode) in table.episodes.iter().enumerate() {
            let (path, row) = &table.sources[i];
            let range = &table.global_rows[i];
            let inconsistent =
                |column: &str, found: usize, expected: String| DataError::Inconsistent {
                    path: path.clone(),
                    field: format!("row {row} column `{column}`"),
                    found: found.to_string(),
                    expected,
                };
            if range.start != next_row {
                problems.push(inconsistent(
                    "dataset_from_index",
                    range.start,
                    format!("{next_row} (the frames of the episodes before)"),
                ));
            }
            if range.end != range.start.saturating_add(episode.length) {
                problems.push(inconsistent(
                    "dataset_to_index",
                    range.end,
                    format!(
                        "{} (dataset_from_index + length)",
                        range.start + episode.length
                    ),
                ));
            }
            next_row = next_row.saturating_add(episode.length);
            if let Some(tasks) = &tasks {
                for task in &episode.tasks {
                    if !tasks.iter().any(|t| t.task == *task) {
                        problems.push(DataError::Invalid {
                            path: path.clone(),
                            field: format!("row {row} column `tasks`"),
                            value: format!("{task:?}"),
                            reason: "task is not in meta/tasks.parquet".to_owned(),
                        });
                    }
                }
            }
        }
        // Every data file holds exactly the rows of its episodes.
        for (rel, rows) in v30::data_file_rows(&root, &table.locations) {
            let expected: usize = table
                .locations
                .iter()
                .zip(&table.episodes)
                .filter(|(l, _)| l.rel_path == rel)
                .map(|(_, e)| e.length)
                .sum();
            if rows != expected {
                problems.push(DataError::Inconsistent {
                    path: root.join(&rel),
                    field: "number of rows".to_owned(),
                    found: rows.to_string(),
                    expected: format!("{expected} (the lengths of the episodes in this file)"),
                });
            }
        }
    }
    let mut report = ValidationReport {
        root,
        problems,
        episodes_checked: 0,
        frames_checked: 0,
    };
    check_info(
        &report.root,
        info,
        table.as_ref().map(|t| t.episodes.as_slice()),
        tasks.as_deref(),
        Version::V3_0,
        &mut report.problems,
    );
    let Some(table) = table else {
        return report;
    };
    check_episodes(
        &mut report,
        info,
        &table.episodes,
        &table.locations,
        tasks.as_deref(),
    );
    report
}

/// Reads every episode's rows and checks their structure and values (both layouts).
fn check_episodes(
    report: &mut ValidationReport,
    info: &Info,
    episodes: &[EpisodeMeta],
    locations: &[v30::Location],
    tasks: Option<&[TaskMeta]>,
) {
    let mut first_frame = 0_usize;
    for (meta, location) in episodes.iter().zip(locations) {
        if let Some(episode) =
            load_episode(&report.root, info, meta, location, &mut report.problems)
        {
            report.episodes_checked += 1;
            report.frames_checked += episode.len();
            check_values(
                &episode,
                meta,
                first_frame,
                info,
                tasks,
                &mut report.problems,
            );
        }
        first_frame = first_frame.saturating_add(meta.length);
    }
}

/// Task indices must be `0..T-1` in order.
fn check_task_indices(path: &Path, tasks: &[TaskMeta], unit: &str, problems: &mut Vec<DataError>) {
    for (i, task) in tasks.iter().enumerate() {
        if task.task_index != i {
            problems.push(DataError::Inconsistent {
                path: path.to_owned(),
                field: match unit {
                    "line" => format!("line {} key `task_index`", i + 1),
                    _ => format!("row {i} column `task_index`"),
                },
                found: task.task_index.to_string(),
                expected: i.to_string(),
            });
        }
    }
}

/// Checks `meta/info.json` against itself and the other meta files.
fn check_info(
    root: &Path,
    info: &Info,
    episodes: Option<&[EpisodeMeta]>,
    tasks: Option<&[TaskMeta]>,
    version: Version,
    problems: &mut Vec<DataError>,
) {
    let path = root.join(INFO_PATH);
    let invalid = |field: String, value: String, reason: &str| DataError::Invalid {
        path: path.clone(),
        field,
        value,
        reason: reason.to_owned(),
    };
    if info.chunks_size == 0 {
        problems.push(invalid(
            "key `chunks_size`".to_owned(),
            "0".to_owned(),
            "must be positive",
        ));
    }
    for name in DEFAULT_FEATURES {
        let want = if name == "timestamp" {
            DType::Float32
        } else {
            DType::Int64
        };
        match info.features.get(name) {
            None => problems.push(invalid(
                format!("key `features.{name}`"),
                "missing".to_owned(),
                "every LeRobot dataset has this default feature",
            )),
            Some(feature) if feature.dtype != want => problems.push(invalid(
                format!("key `features.{name}.dtype`"),
                feature.dtype.to_string(),
                &format!("the default feature `{name}` is {want}"),
            )),
            Some(_) => {}
        }
    }
    let mut total = |key: &str, found: usize, expected: usize, what: &str| {
        if found != expected {
            problems.push(DataError::Inconsistent {
                path: path.clone(),
                field: format!("key `{key}`"),
                found: found.to_string(),
                expected: format!("{expected} ({what})"),
            });
        }
    };
    let (episode_file, task_file) = match version {
        Version::V2_1 => ("meta/episodes.jsonl", "meta/tasks.jsonl"),
        Version::V3_0 => ("meta/episodes/*.parquet", "meta/tasks.parquet"),
    };
    if let Some(episodes) = episodes {
        let frames = episodes
            .iter()
            .fold(0_usize, |acc, e| acc.saturating_add(e.length));
        total(
            "total_episodes",
            info.total_episodes,
            episodes.len(),
            &format!("episodes in {episode_file}"),
        );
        total(
            "total_frames",
            info.total_frames,
            frames,
            &format!("sum of {episode_file} lengths"),
        );
        if version == Version::V2_1
            && let Some(chunks) = episodes.len().checked_div(info.chunks_size)
        {
            let chunks = chunks + usize::from(episodes.len() % info.chunks_size != 0);
            total(
                "total_chunks",
                info.total_chunks.unwrap_or(0),
                chunks,
                "episodes / chunks_size, rounded up",
            );
        }
    }
    if let Some(tasks) = tasks {
        total(
            "total_tasks",
            info.total_tasks,
            tasks.len(),
            &format!("tasks in {task_file}"),
        );
    }
}

/// Value checks on one decoded episode (its structure was checked while loading).
fn check_values(
    episode: &Episode,
    meta: &EpisodeMeta,
    first_frame: usize,
    info: &Info,
    tasks: Option<&[TaskMeta]>,
    problems: &mut Vec<DataError>,
) {
    let path = episode.path();
    // Rows in messages are rows of the file (in v3.0 it holds other episodes before this one).
    let base = episode.first_row();
    for (name, column) in episode.columns() {
        let per_frame = column.shape().iter().product::<usize>().max(1);
        let non_finite = |values: &mut dyn Iterator<Item = f64>| {
            let mut first = None;
            let mut count = 0;
            for (i, v) in values.enumerate() {
                if !v.is_finite() {
                    count += 1;
                    first.get_or_insert((i, v));
                }
            }
            first.map(|(i, value)| DataError::NonFinite {
                path: path.to_owned(),
                column: name.clone(),
                row: base + i / per_frame,
                element: element_label(i % per_frame, column.shape()),
                value,
                count,
            })
        };
        let problem = match column.data() {
            ColumnData::F32(values) => non_finite(&mut values.iter().map(|&v| f64::from(v))),
            ColumnData::F64(values) => non_finite(&mut values.iter().copied()),
            _ => None,
        };
        problems.extend(problem);
    }

    let ints = |name: &str| {
        episode.column(name).and_then(|c| match c.data() {
            ColumnData::I64(values) => Some(values.as_slice()),
            _ => None,
        })
    };
    let mut sequence = |name: &str, expected: &dyn Fn(usize) -> i128| {
        if let Some(values) = ints(name)
            && let Some((row, &found)) = values
                .iter()
                .enumerate()
                .find(|&(row, &v)| i128::from(v) != expected(row))
        {
            problems.push(DataError::Inconsistent {
                path: path.to_owned(),
                field: format!("column `{name}` row {}", base + row),
                found: found.to_string(),
                expected: expected(row).to_string(),
            });
        }
    };
    let episode_index = meta.episode_index as i128;
    sequence("episode_index", &|_| episode_index);
    sequence("frame_index", &|row| row as i128);
    let first = first_frame as i128;
    sequence("index", &|row| first + row as i128);

    if let (Some(values), Some(tasks)) = (ints("task_index"), tasks)
        && let Some((row, &found)) = values.iter().enumerate().find(|&(_, &v)| {
            usize::try_from(v)
                .ok()
                .and_then(|v| tasks.get(v))
                .is_none_or(|t| !meta.tasks.contains(&t.task))
        })
    {
        problems.push(DataError::Inconsistent {
            path: path.to_owned(),
            field: format!("column `task_index` row {}", base + row),
            found: found.to_string(),
            expected: format!(
                "the task_index of one of the episode's tasks {:?}",
                meta.tasks
            ),
        });
    }

    if let Some(ColumnData::F32(ts)) = episode.column("timestamp").map(crate::reader::Column::data)
        && info.fps > 0
    {
        let period = 1.0 / f64::from(info.fps);
        let off = ts.windows(2).enumerate().find(|(_, w)| {
            let step = f64::from(w[1]) - f64::from(w[0]);
            (step - period).abs() > TIMESTAMP_TOLERANCE_S
        });
        if let Some((row, w)) = off {
            problems.push(DataError::Inconsistent {
                path: path.to_owned(),
                field: format!("column `timestamp` row {}", base + row + 1),
                found: format!(
                    "{} (step {} s after row {})",
                    w[1],
                    f64::from(w[1]) - f64::from(w[0]),
                    base + row
                ),
                expected: format!(
                    "a step of 1/fps = {period} s (tolerance {TIMESTAMP_TOLERANCE_S} s)"
                ),
            });
        }
    }
}
