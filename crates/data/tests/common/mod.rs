//! Shared fixtures of the integration tests: a hand-made PNG encoder, a sample spec and episodes, and
//! helpers that rewrite parquet and JSON files to build broken datasets.

// Each test binary uses a different subset of these helpers.
#![allow(dead_code)]

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{Array, ArrayRef, RecordBatch};
use arrow_schema::{Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use vigil_data::{
    DType, DatasetSpec, DatasetWriter, EpisodeBuffer, FeatureSpec, Version, WriteOptions,
};

/// CRC-32 (IEEE), as PNG chunks use.
pub fn crc32(data: &[u8]) -> u32 {
    let mut crc = 0xffff_ffff_u32;
    for &byte in data {
        crc ^= u32::from(byte);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                0xedb8_8320 ^ (crc >> 1)
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// Adler-32, as zlib streams end with.
pub fn adler32(data: &[u8]) -> u32 {
    let (mut a, mut b) = (1_u32, 0_u32);
    for &byte in data {
        a = (a + u32::from(byte)) % 65_521;
        b = (b + a) % 65_521;
    }
    (b << 16) | a
}

fn png_chunk(out: &mut Vec<u8>, kind: [u8; 4], data: &[u8]) {
    out.extend((data.len() as u32).to_be_bytes());
    let mut body = kind.to_vec();
    body.extend(data);
    out.extend(&body);
    out.extend(crc32(&body).to_be_bytes());
}

/// An 8-bit RGB PNG whose image data is a zlib stream of stored (uncompressed) deflate blocks: a valid PNG,
/// byte-identical to `png()` of `scripts/fixtures/make_lerobot_fixture.py` for the same pixels.
pub fn png_rgb(width: u32, height: u32, pixel: impl Fn(u32, u32) -> [u8; 3]) -> Vec<u8> {
    let mut raw = Vec::new();
    for y in 0..height {
        raw.push(0); // filter type None
        for x in 0..width {
            raw.extend(pixel(x, y));
        }
    }
    let mut zlib = vec![0x78, 0x01];
    let blocks: Vec<&[u8]> = if raw.is_empty() {
        vec![&[]]
    } else {
        raw.chunks(65_535).collect()
    };
    for (i, block) in blocks.iter().enumerate() {
        zlib.push(u8::from(i + 1 == blocks.len()));
        let len = block.len() as u16;
        zlib.extend(len.to_le_bytes());
        zlib.extend((!len).to_le_bytes());
        zlib.extend(*block);
    }
    zlib.extend(adler32(&raw).to_be_bytes());
    let mut ihdr = Vec::new();
    ihdr.extend(width.to_be_bytes());
    ihdr.extend(height.to_be_bytes());
    ihdr.extend([8, 2, 0, 0, 0]);
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png_chunk(&mut png, *b"IHDR", &ihdr);
    png_chunk(&mut png, *b"IDAT", &zlib);
    png_chunk(&mut png, *b"IEND", &[]);
    png
}

/// The sample image of frame `frame` of episode `episode`: 4x4 RGB.
pub fn sample_png(episode: usize, frame: usize) -> Vec<u8> {
    png_rgb(4, 4, |x, y| {
        [
            ((40 * episode + 10 * frame) % 256) as u8,
            ((60 * x + 10 * y) % 256) as u8,
            ((255 + 256 * 4 - 20 * frame) % 256) as u8,
        ]
    })
}

/// Shape of the sampled action-chunk batch feature `action.samples`: (B, h, A).
pub const SAMPLES_SHAPE: [usize; 3] = [3, 4, 2];

/// The sample spec: vectors, a (B, h, A) batch, scalars of each dtype, an image and a string.
pub fn sample_spec() -> DatasetSpec {
    DatasetSpec::new(10, "pusht")
        .with_feature(
            "observation.state",
            FeatureSpec::new(DType::Float32, [2])
                .with_names(serde_json::json!({"motors": ["x", "y"]})),
        )
        .with_feature("action", FeatureSpec::new(DType::Float32, [2]))
        .with_feature(
            "action.samples",
            FeatureSpec::new(DType::Float32, SAMPLES_SHAPE),
        )
        .with_feature(
            "observation.environment_state",
            FeatureSpec::new(DType::Float64, [3]),
        )
        .with_feature("observation.contacts", FeatureSpec::new(DType::Int64, [2]))
        .with_feature("next.reward", FeatureSpec::new(DType::Float32, [1]))
        .with_feature("next.done", FeatureSpec::new(DType::Bool, [1]))
        .with_feature(
            "observation.image",
            FeatureSpec::new(DType::Image, [4, 4, 3])
                .with_names(serde_json::json!(["height", "width", "channel"])),
        )
        .with_feature("annotation", FeatureSpec::new(DType::String, [1]))
}

/// Per-frame values of the sample episodes, simple functions of (episode, frame).
pub fn state(episode: usize, frame: usize) -> [f32; 2] {
    [episode as f32 * 10.0 + frame as f32, frame as f32 * 0.5]
}

/// The sample action of a frame.
pub fn action(episode: usize, frame: usize) -> [f32; 2] {
    [frame as f32 * 0.25, -(episode as f32)]
}

/// The sample (B, h, A) batch of a frame, flat.
pub fn samples(episode: usize, frame: usize) -> Vec<f32> {
    (0..SAMPLES_SHAPE.iter().product::<usize>())
        .map(|k| (episode * 1000 + frame * 100 + k) as f32)
        .collect()
}

/// Sample episode `episode` with `frames` frames, task by parity, `success` for even episodes, and vigil's
/// per-episode fields in `extra`.
pub fn sample_episode(episode: usize, frames: usize) -> EpisodeBuffer {
    let task = if episode.is_multiple_of(2) {
        "push the T onto the target"
    } else {
        "hold the T still"
    };
    let mut buffer = EpisodeBuffer::new(task);
    buffer.success = Some(episode.is_multiple_of(2));
    buffer.extra.insert(
        "variation".into(),
        serde_json::json!(format!("friction-{episode}")),
    );
    buffer.extra.insert(
        "quality".into(),
        serde_json::json!(if episode == 0 { "expert" } else { "medium" }),
    );
    buffer
        .extra
        .insert("seed".into(), serde_json::json!(1000 + episode));
    buffer.extra.insert(
        "max_coverage".into(),
        serde_json::json!(0.5 + episode as f64 / 8.0),
    );
    for frame in 0..frames {
        let last = frame + 1 == frames;
        buffer
            .append("observation.state", state(episode, frame).to_vec())
            .unwrap();
        buffer
            .append("action", action(episode, frame).to_vec())
            .unwrap();
        buffer
            .append("action.samples", samples(episode, frame))
            .unwrap();
        buffer
            .append(
                "observation.environment_state",
                vec![frame as f64, -1.5, episode as f64 / 3.0],
            )
            .unwrap();
        buffer
            .append(
                "observation.contacts",
                vec![frame as i64 % 2, -(episode as i64)],
            )
            .unwrap();
        buffer
            .append("next.reward", vec![if last { 1.0_f32 } else { 0.0 }])
            .unwrap();
        buffer.append("next.done", vec![last]).unwrap();
        buffer
            .append(
                "observation.image",
                vigil_data::ColumnData::Image(vec![sample_png(episode, frame)]),
            )
            .unwrap();
        buffer
            .append("annotation", vec![format!("ep{episode} frame{frame}")])
            .unwrap();
    }
    buffer
}

/// Write options for the v2.1 layout (the layout the v2.1 tests edit by hand).
pub fn v21() -> WriteOptions {
    WriteOptions {
        version: Version::V2_1,
        ..WriteOptions::default()
    }
}

/// Writes and finishes the sample dataset in the v2.1 layout with episodes of the given lengths at `dir`.
pub fn write_sample(dir: &Path, lengths: &[usize]) -> PathBuf {
    write_sample_with(dir, lengths, v21())
}

/// Writes and finishes the sample dataset with `options` (e.g. the default v3.0 layout).
pub fn write_sample_with(dir: &Path, lengths: &[usize], options: WriteOptions) -> PathBuf {
    let mut writer = DatasetWriter::create_with(dir, sample_spec(), options).unwrap();
    for (episode, &frames) in lengths.iter().enumerate() {
        assert_eq!(
            writer
                .add_episode(&sample_episode(episode, frames))
                .unwrap(),
            episode
        );
    }
    writer.finish().unwrap()
}

/// Path of episode `episode`'s data file in a dataset at `root` (chunk 0).
pub fn episode_file(root: &Path, episode: usize) -> PathBuf {
    root.join(format!("data/chunk-000/episode_{episode:06}.parquet"))
}

/// Reads a parquet file into one record batch.
pub fn read_batch(path: &Path) -> RecordBatch {
    let file = fs::File::open(path).unwrap();
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .unwrap()
        .build()
        .unwrap();
    let batches: Vec<RecordBatch> = reader.map(Result::unwrap).collect();
    assert_eq!(
        batches.len(),
        1,
        "test files are small enough for one batch"
    );
    batches.into_iter().next().unwrap()
}

/// Writes one record batch to a parquet file.
pub fn write_batch(path: &Path, batch: &RecordBatch) {
    let file = fs::File::create(path).unwrap();
    let mut writer = ArrowWriter::try_new(file, batch.schema(), None).unwrap();
    writer.write(batch).unwrap();
    writer.close().unwrap();
}

/// Rewrites a parquet file through `edit`.
pub fn rewrite_parquet(path: &Path, edit: impl FnOnce(RecordBatch) -> RecordBatch) {
    let batch = edit(read_batch(path));
    write_batch(path, &batch);
}

/// `batch` with column `name` replaced by `array` (whose type may differ).
pub fn replace_column(batch: &RecordBatch, name: &str, array: ArrayRef) -> RecordBatch {
    edit_columns(batch, name, Some(array))
}

/// `batch` with column `name` (not yet in it) appended.
pub fn add_column(batch: &RecordBatch, name: &str, array: ArrayRef) -> RecordBatch {
    let schema = batch.schema();
    let mut fields: Vec<Field> = schema.fields().iter().map(|f| f.as_ref().clone()).collect();
    fields.push(Field::new(name, array.data_type().clone(), true));
    let mut columns = batch.columns().to_vec();
    columns.push(array);
    RecordBatch::try_new(Arc::new(Schema::new(fields)), columns).unwrap()
}

/// `batch` without column `name`.
pub fn drop_column(batch: &RecordBatch, name: &str) -> RecordBatch {
    edit_columns(batch, name, None)
}

fn edit_columns(batch: &RecordBatch, name: &str, mut array: Option<ArrayRef>) -> RecordBatch {
    let schema = batch.schema();
    let mut fields = Vec::new();
    let mut columns = Vec::new();
    for (field, column) in schema.fields().iter().zip(batch.columns()) {
        if field.name() == name {
            if let Some(array) = array.take() {
                fields.push(Field::new(name, array.data_type().clone(), true));
                columns.push(array);
            }
        } else {
            fields.push(field.as_ref().clone());
            columns.push(Arc::clone(column));
        }
    }
    RecordBatch::try_new(Arc::new(Schema::new(fields)), columns).unwrap()
}

/// The column `name` of `batch`.
pub fn column<'a>(batch: &'a RecordBatch, name: &str) -> &'a dyn Array {
    batch.column_by_name(name).unwrap().as_ref()
}

/// Copies a directory tree.
pub fn copy_dir(from: &Path, to: &Path) {
    fs::create_dir_all(to).unwrap();
    for entry in fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// Edits a JSON file through `edit`.
pub fn edit_json(path: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let mut value: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(path).unwrap()).unwrap();
    edit(&mut value);
    fs::write(path, serde_json::to_string_pretty(&value).unwrap()).unwrap();
}

/// Edits the lines of a JSON-lines file through `edit`.
pub fn edit_jsonl(path: &Path, edit: impl FnOnce(&mut Vec<serde_json::Value>)) {
    let mut lines: Vec<serde_json::Value> = fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    edit(&mut lines);
    let text: String = lines.iter().map(|l| l.to_string() + "\n").collect();
    fs::write(path, text).unwrap();
}

/// The problems of `validate(root)` as strings.
pub fn problems(root: &Path) -> Vec<String> {
    vigil_data::validate(root)
        .unwrap()
        .problems()
        .iter()
        .map(ToString::to_string)
        .collect()
}

/// Asserts that some problem contains every one of `needles`, and returns it.
pub fn assert_problem(problems: &[String], needles: &[&str]) -> String {
    problems
        .iter()
        .find(|p| needles.iter().all(|n| p.contains(n)))
        .cloned()
        .unwrap_or_else(|| {
            panic!("no problem contains all of {needles:?}; problems: {problems:#?}")
        })
}
