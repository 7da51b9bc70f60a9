//! Conversions between [`ColumnData`] and arrow arrays, and parquet file I/O.
//!
//! Writing: a scalar feature (`shape` `[1]`) is a plain column; `[n]` is a `FixedSizeList<n>`; `[a, b, c]` is
//! `FixedSizeList<a>` of `FixedSizeList<b>` of `FixedSizeList<c>`; an image is a struct `{bytes, path}` (the
//! Hugging Face `Image` feature). The schema carries the Hugging Face `huggingface` metadata so that
//! `datasets` decodes the columns with the right features.
//!
//! Reading is lenient about the list flavour: `List`, `LargeList` and `FixedSizeList` are all accepted at each
//! level (pyarrow and older `datasets` versions write variable-length lists), as long as every row has the
//! same length.

use std::fs::File;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::cast::AsArray as _;
use arrow_array::types::{
    Float16Type, Float32Type, Float64Type, Int8Type, Int16Type, Int32Type, Int64Type, UInt8Type,
    UInt16Type, UInt32Type, UInt64Type,
};
use arrow_array::{
    Array, ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Float64Array,
    GenericListArray, Int64Array, OffsetSizeTrait, RecordBatch, StringArray, StructArray,
};
use arrow_schema::{ArrowError, DataType, Field, Fields, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::{ParquetRecordBatchReaderBuilder, RowSelection, RowSelector};
use parquet::basic::Compression;
use parquet::errors::ParquetError;
use parquet::file::properties::WriterProperties;
use serde_json::{Value, json};

use crate::buffer::ColumnData;
use crate::error::{DataError, Result};
use crate::fsutil;
use crate::spec::{DType, FeatureSpec};

/// Rows per record batch when reading.
const READ_BATCH_ROWS: usize = 65_536;

/// Builds the arrow array of one column. `data` must already hold `frames * values_per_frame` values.
pub(crate) fn encode_column(
    data: &ColumnData,
    feature: &FeatureSpec,
) -> std::result::Result<ArrayRef, ArrowError> {
    let leaf: ArrayRef = match data {
        ColumnData::F32(v) => Arc::new(Float32Array::from(v.clone())),
        ColumnData::F64(v) => Arc::new(Float64Array::from(v.clone())),
        ColumnData::I64(v) => Arc::new(Int64Array::from(v.clone())),
        ColumnData::Bool(v) => Arc::new(BooleanArray::from(v.clone())),
        ColumnData::String(v) => Arc::new(StringArray::from_iter_values(v)),
        ColumnData::Image(v) => return Ok(Arc::new(image_struct(v)?)),
    };
    if feature.is_scalar() {
        return Ok(leaf);
    }
    let mut array = leaf;
    for &dim in feature.shape.iter().rev() {
        let size = i32::try_from(dim).map_err(|_| {
            ArrowError::InvalidArgumentError(format!("list size {dim} exceeds i32"))
        })?;
        let item = Arc::new(Field::new("item", array.data_type().clone(), true));
        array = Arc::new(FixedSizeListArray::try_new(item, size, array, None)?);
    }
    Ok(array)
}

/// The fields of the Hugging Face `Image` struct.
fn image_fields() -> Fields {
    Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ])
}

fn image_struct(pngs: &[Vec<u8>]) -> std::result::Result<StructArray, ArrowError> {
    let bytes: ArrayRef = Arc::new(BinaryArray::from_iter_values(pngs.iter()));
    let path: ArrayRef = Arc::new(StringArray::new_null(pngs.len()));
    StructArray::try_new(image_fields(), vec![bytes, path], None)
}

/// The Hugging Face `datasets` feature description of one feature.
fn hf_feature(feature: &FeatureSpec) -> Value {
    if feature.dtype == DType::Image {
        return json!({"_type": "Image"});
    }
    let mut value = json!({"dtype": feature.dtype.as_str(), "_type": "Value"});
    if !feature.is_scalar() {
        for &dim in feature.shape.iter().rev() {
            value = json!({"feature": value, "length": dim, "_type": "Sequence"});
        }
    }
    value
}

/// The arrow schema of a data file, with the `huggingface` metadata entry.
pub(crate) fn schema_for<'a>(
    columns: impl Iterator<Item = (&'a str, &'a FeatureSpec, &'a DataType)>,
) -> Schema {
    let mut fields = Vec::new();
    let mut hf = serde_json::Map::new();
    for (name, feature, data_type) in columns {
        fields.push(Field::new(name, data_type.clone(), true));
        hf.insert(name.to_owned(), hf_feature(feature));
    }
    let metadata = json!({"info": {"features": hf}}).to_string();
    let metadata: std::collections::HashMap<String, String> =
        [("huggingface".to_owned(), metadata)].into_iter().collect();
    Schema::new(fields).with_metadata(metadata)
}

/// Writes `batch` to `path` atomically (temporary file, fsync, rename), snappy-compressed as pyarrow does.
pub(crate) fn write_parquet_atomic(path: &Path, batch: &RecordBatch) -> Result<()> {
    let tmp = fsutil::tmp_path(path);
    let write_err = |source: ParquetError| DataError::ParquetWrite {
        path: path.to_owned(),
        source,
    };
    let file = File::create(&tmp).map_err(|e| DataError::io(&tmp, e))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .build();
    let mut writer = ArrowWriter::try_new(file, batch.schema(), Some(props)).map_err(write_err)?;
    writer.write(batch).map_err(write_err)?;
    let file = writer.into_inner().map_err(write_err)?;
    file.sync_all().map_err(|e| DataError::io(&tmp, e))?;
    drop(file);
    fsutil::rename_synced(&tmp, path)
}

/// Reads every record batch of a parquet file.
///
/// A file that is missing gives [`DataError::MissingFile`]; one that is truncated or not parquet gives
/// [`DataError::Parquet`]. A panic inside the parquet decoder on a corrupt file is caught and reported the same
/// way, so that no input makes the caller panic.
pub(crate) fn read_parquet(path: &Path) -> Result<(SchemaRef, Vec<RecordBatch>)> {
    read_parquet_rows(path, None).map(|(schema, batches, _)| (schema, batches))
}

/// Reads the rows `rows` (all rows if `None`) of a parquet file; returns the schema, the batches of those rows
/// and the file's total row count. Only the row groups that overlap `rows` are decoded, so reading one
/// episode of a many-episode v3.0 file is cheap. Errors as [`read_parquet`]; a range past the end of the file
/// gives the rows that exist (the caller compares counts).
pub(crate) fn read_parquet_rows(
    path: &Path,
    rows: Option<std::ops::Range<usize>>,
) -> Result<(SchemaRef, Vec<RecordBatch>, usize)> {
    let file = open_for_read(path)?;
    let size = file.metadata().map_err(|e| DataError::io(path, e))?.len();
    let parquet_err = |source: ParquetError| DataError::Parquet {
        path: path.to_owned(),
        size,
        source,
    };
    let read = catch_unwind(AssertUnwindSafe(
        || -> std::result::Result<(SchemaRef, Vec<RecordBatch>, usize), ParquetError> {
            let builder =
                ParquetRecordBatchReaderBuilder::try_new(file)?.with_batch_size(READ_BATCH_ROWS);
            let schema = builder.schema().clone();
            let group_rows: Vec<usize> = builder
                .metadata()
                .row_groups()
                .iter()
                .map(|g| usize::try_from(g.num_rows()).unwrap_or(0))
                .collect();
            let total: usize = group_rows.iter().sum();
            let builder = match rows {
                None => builder,
                Some(range) => {
                    // The row groups overlapping `range`, and a selection within them.
                    let mut groups = Vec::new();
                    let mut first_row = None;
                    let mut start = 0;
                    for (g, &n) in group_rows.iter().enumerate() {
                        let end = start + n;
                        if end > range.start && start < range.end {
                            groups.push(g);
                            first_row.get_or_insert(start);
                        }
                        start = end;
                    }
                    let first_row = first_row.unwrap_or(total);
                    let selected_rows: usize = groups.iter().map(|&g| group_rows[g]).sum();
                    let skip = range.start.saturating_sub(first_row).min(selected_rows);
                    let take = range.len().min(selected_rows - skip);
                    let selection = RowSelection::from(vec![
                        RowSelector::skip(skip),
                        RowSelector::select(take),
                        RowSelector::skip(selected_rows - skip - take),
                    ]);
                    builder
                        .with_row_groups(groups)
                        .with_row_selection(selection)
                }
            };
            let batches = builder
                .build()?
                .map(|batch| batch.map_err(|e| ParquetError::ArrowError(e.to_string())))
                .collect::<std::result::Result<_, _>>()?;
            Ok((schema, batches, total))
        },
    ));
    match read {
        Ok(read) => read.map_err(parquet_err),
        Err(panic) => Err(parquet_err(ParquetError::General(format!(
            "corrupt file: {}",
            panic_message(&panic)
        )))),
    }
}

fn open_for_read(path: &Path) -> Result<File> {
    match File::open(path) {
        Ok(file) => Ok(file),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err(DataError::MissingFile {
            path: path.to_owned(),
        }),
        Err(e) => Err(DataError::io(path, e)),
    }
}

fn panic_message(panic: &Box<dyn std::any::Any + Send>) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "decoder panicked".to_owned())
}

/// A parquet file written batch by batch into `<path>.tmp` (snappy, as pyarrow) and published by
/// [`ParquetFileWriter::finish`] with fsync + rename, so that `path` is either absent or complete.
pub(crate) struct ParquetFileWriter {
    path: PathBuf,
    writer: ArrowWriter<File>,
}

impl ParquetFileWriter {
    /// Creates `<path>.tmp` for a file of `schema`.
    pub(crate) fn create(path: &Path, schema: SchemaRef) -> Result<Self> {
        let tmp = fsutil::tmp_path(path);
        let file = File::create(&tmp).map_err(|e| DataError::io(&tmp, e))?;
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .build();
        let writer = ArrowWriter::try_new(file, schema, Some(props)).map_err(|source| {
            DataError::ParquetWrite {
                path: path.to_owned(),
                source,
            }
        })?;
        Ok(Self {
            path: path.to_owned(),
            writer,
        })
    }

    /// Writes `batches` as one row group of their own.
    pub(crate) fn write_row_group(&mut self, batches: &[RecordBatch]) -> Result<()> {
        let write_err = |source: ParquetError| DataError::ParquetWrite {
            path: self.path.clone(),
            source,
        };
        for batch in batches {
            self.writer.write(batch).map_err(write_err)?;
        }
        self.writer.flush().map_err(write_err)
    }

    /// Bytes written so far (complete row groups).
    pub(crate) fn bytes_written(&self) -> usize {
        self.writer.bytes_written()
    }

    /// Writes the footer, fsyncs and renames the file into place.
    pub(crate) fn finish(self) -> Result<()> {
        let path = self.path;
        let file = self
            .writer
            .into_inner()
            .map_err(|source| DataError::ParquetWrite {
                path: path.clone(),
                source,
            })?;
        let tmp = fsutil::tmp_path(&path);
        file.sync_all().map_err(|e| DataError::io(&tmp, e))?;
        drop(file);
        fsutil::rename_synced(&tmp, &path)
    }
}

/// One value of an arrow array as JSON, for metadata tables (`meta/episodes/*.parquet`,
/// `meta/tasks.parquet`): booleans, integers, floats (non-finite as null), strings, binary (as null), lists
/// of any kind, structs and nulls. `Err` names the arrow type that has no JSON form here.
pub(crate) fn json_value(array: &dyn Array, row: usize) -> std::result::Result<Value, String> {
    if array.is_null(row) {
        return Ok(Value::Null);
    }
    let float = |v: f64| serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number);
    let list = |values: ArrayRef| -> std::result::Result<Value, String> {
        (0..values.len())
            .map(|i| json_value(values.as_ref(), i))
            .collect::<std::result::Result<Vec<_>, _>>()
            .map(Value::Array)
    };
    Ok(match array.data_type() {
        // Null columns, and binary (no JSON form; metadata tables hold none).
        DataType::Null | DataType::Binary | DataType::LargeBinary | DataType::BinaryView => {
            Value::Null
        }
        DataType::Boolean => Value::Bool(array.as_boolean().value(row)),
        DataType::Int8 => array.as_primitive::<Int8Type>().value(row).into(),
        DataType::Int16 => array.as_primitive::<Int16Type>().value(row).into(),
        DataType::Int32 => array.as_primitive::<Int32Type>().value(row).into(),
        DataType::Int64 => array.as_primitive::<Int64Type>().value(row).into(),
        DataType::UInt8 => array.as_primitive::<UInt8Type>().value(row).into(),
        DataType::UInt16 => array.as_primitive::<UInt16Type>().value(row).into(),
        DataType::UInt32 => array.as_primitive::<UInt32Type>().value(row).into(),
        DataType::UInt64 => array.as_primitive::<UInt64Type>().value(row).into(),
        DataType::Float16 => float(f64::from(array.as_primitive::<Float16Type>().value(row))),
        DataType::Float32 => float(f64::from(array.as_primitive::<Float32Type>().value(row))),
        DataType::Float64 => float(array.as_primitive::<Float64Type>().value(row)),
        DataType::Utf8 => array.as_string::<i32>().value(row).into(),
        DataType::LargeUtf8 => array.as_string::<i64>().value(row).into(),
        DataType::Utf8View => array.as_string_view().value(row).into(),
        DataType::List(_) => list(array.as_list::<i32>().value(row))?,
        DataType::LargeList(_) => list(array.as_list::<i64>().value(row))?,
        DataType::FixedSizeList(..) => list(array.as_fixed_size_list().value(row))?,
        DataType::Struct(fields) => {
            let strukt = array.as_struct();
            let mut map = serde_json::Map::new();
            for (field, column) in fields.iter().zip(strukt.columns()) {
                map.insert(field.name().clone(), json_value(column.as_ref(), row)?);
            }
            Value::Object(map)
        }
        other => return Err(other.to_string()),
    })
}

/// A decoded column: flat values, the per-row list dimensions (`[]` for a scalar column) and the leaf type.
#[derive(Debug)]
pub(crate) struct Decoded {
    pub data: ColumnData,
    pub dims: Vec<usize>,
    pub leaf: DataType,
}

/// Why a column could not be decoded; the caller adds path and column name.
#[derive(Debug, PartialEq)]
pub(crate) enum DecodeError {
    /// The arrow type (shown as given) is not one vigil reads.
    Unsupported(String),
    /// Row `row` (a frame) has a null.
    Null { row: usize },
    /// Row `row` has a list of length `found` at nesting level `level` that differs from the expected (or the
    /// first row's) length.
    Shape {
        row: usize,
        level: usize,
        found: usize,
    },
    /// The list offsets or a value are out of range.
    Corrupt(String),
}

/// Decodes one column. `expected` is the declared list dimensions (`[]` for a scalar); when given, each list
/// level must have exactly that length. Without it, each level must merely have a uniform length.
pub(crate) fn decode_column(
    array: &dyn Array,
    expected: Option<&[usize]>,
) -> std::result::Result<Decoded, DecodeError> {
    let mut dims = Vec::new();
    let (data, leaf) = decode_level(array, 1, expected, &mut dims)?;
    Ok(Decoded { data, dims, leaf })
}

/// Fails with the first null of `array`, as a frame row (`outer` elements of this level per frame).
fn check_nulls(array: &dyn Array, outer: usize) -> std::result::Result<(), DecodeError> {
    if let Some(nulls) = array.nulls()
        && nulls.null_count() > 0
        && let Some(index) = (0..array.len()).find(|&i| nulls.is_null(i))
    {
        return Err(DecodeError::Null {
            row: index / outer.max(1),
        });
    }
    Ok(())
}

fn decode_level(
    array: &dyn Array,
    outer: usize,
    expected: Option<&[usize]>,
    dims: &mut Vec<usize>,
) -> std::result::Result<(ColumnData, DataType), DecodeError> {
    let level = dims.len();
    let expected_len = expected.and_then(|e| e.get(level).copied());
    let unsupported = || DecodeError::Unsupported(array.data_type().to_string());
    let is_list = matches!(
        array.data_type(),
        DataType::List(_) | DataType::LargeList(_) | DataType::FixedSizeList(_, _)
    );
    if is_list && expected.is_some_and(|e| level >= e.len()) {
        // More list levels than declared.
        return Err(unsupported());
    }
    let (child, width) = match array.data_type() {
        DataType::List(_) => list_child(
            array.as_list_opt::<i32>().ok_or_else(unsupported)?,
            outer,
            level,
            expected_len,
        )?,
        DataType::LargeList(_) => list_child(
            array.as_list_opt::<i64>().ok_or_else(unsupported)?,
            outer,
            level,
            expected_len,
        )?,
        DataType::FixedSizeList(_, _) => {
            let list = array.as_fixed_size_list_opt().ok_or_else(unsupported)?;
            check_nulls(list, outer)?;
            let width = usize::try_from(list.value_length())
                .map_err(|_| DecodeError::Corrupt(format!("list size {}", list.value_length())))?;
            if let Some(want) = expected_len
                && want != width
            {
                return Err(DecodeError::Shape {
                    row: 0,
                    level,
                    found: width,
                });
            }
            let total = list
                .len()
                .checked_mul(width)
                .filter(|&t| t <= list.values().len())
                .ok_or_else(|| {
                    DecodeError::Corrupt("fixed-size list values out of range".to_owned())
                })?;
            (list.values().slice(0, total), width)
        }
        _ => {
            if let Some(want) = expected_len {
                // A declared list dimension but a scalar column: `[1]` may be stored as a scalar.
                if !(level == 0 && want == 1 && expected.is_some_and(|e| e.len() == 1)) {
                    return Err(DecodeError::Unsupported(array.data_type().to_string()));
                }
            }
            return decode_leaf(array, outer, level);
        }
    };
    dims.push(width);
    decode_level(
        child.as_ref(),
        outer.saturating_mul(width.max(1)),
        expected,
        dims,
    )
}

/// The child values of a list array whose rows all have the same length, and that length.
fn list_child<O: OffsetSizeTrait>(
    list: &GenericListArray<O>,
    outer: usize,
    level: usize,
    expected_len: Option<usize>,
) -> std::result::Result<(ArrayRef, usize), DecodeError> {
    check_nulls(list, outer)?;
    let offsets = list.value_offsets();
    let corrupt = || DecodeError::Corrupt("list offsets out of range".to_owned());
    let offset = |i: usize| {
        offsets
            .get(i)
            .and_then(|o| o.to_usize())
            .ok_or_else(corrupt)
    };
    let start = offset(0)?;
    let mut width = expected_len;
    for i in 0..list.len() {
        let len = offset(i + 1)?.checked_sub(offset(i)?).ok_or_else(corrupt)?;
        match width {
            Some(w) if w != len => {
                return Err(DecodeError::Shape {
                    row: i / outer.max(1),
                    level,
                    found: len,
                });
            }
            Some(_) => {}
            None => width = Some(len),
        }
    }
    let width = width.unwrap_or(0);
    let total = list.len().checked_mul(width).ok_or_else(corrupt)?;
    if start
        .checked_add(total)
        .is_none_or(|end| end > list.values().len())
    {
        return Err(corrupt());
    }
    Ok((list.values().slice(start, total), width))
}

fn decode_leaf(
    array: &dyn Array,
    outer: usize,
    level: usize,
) -> std::result::Result<(ColumnData, DataType), DecodeError> {
    check_nulls(array, outer)?;
    let data_type = array.data_type().clone();
    let unsupported = || DecodeError::Unsupported(data_type.to_string());
    macro_rules! ints {
        ($t:ty) => {
            ColumnData::I64(
                array
                    .as_primitive_opt::<$t>()
                    .ok_or_else(unsupported)?
                    .values()
                    .iter()
                    .map(|&v| i64::from(v))
                    .collect(),
            )
        };
    }
    let data = match &data_type {
        DataType::Float16 => ColumnData::F32(
            array
                .as_primitive_opt::<Float16Type>()
                .ok_or_else(unsupported)?
                .values()
                .iter()
                .map(|v| v.to_f32())
                .collect(),
        ),
        DataType::Float32 => ColumnData::F32(
            array
                .as_primitive_opt::<Float32Type>()
                .ok_or_else(unsupported)?
                .values()
                .to_vec(),
        ),
        DataType::Float64 => ColumnData::F64(
            array
                .as_primitive_opt::<Float64Type>()
                .ok_or_else(unsupported)?
                .values()
                .to_vec(),
        ),
        DataType::Int64 => ColumnData::I64(
            array
                .as_primitive_opt::<Int64Type>()
                .ok_or_else(unsupported)?
                .values()
                .to_vec(),
        ),
        DataType::Int32 => ints!(Int32Type),
        DataType::Int16 => ints!(Int16Type),
        DataType::Int8 => ints!(Int8Type),
        DataType::UInt32 => ints!(UInt32Type),
        DataType::UInt16 => ints!(UInt16Type),
        DataType::UInt8 => ints!(UInt8Type),
        DataType::UInt64 => {
            let values = array
                .as_primitive_opt::<UInt64Type>()
                .ok_or_else(unsupported)?
                .values();
            let mut out = Vec::with_capacity(values.len());
            for (i, &v) in values.iter().enumerate() {
                out.push(i64::try_from(v).map_err(|_| {
                    DecodeError::Corrupt(format!(
                        "row {} value {v} does not fit int64",
                        i / outer.max(1)
                    ))
                })?);
            }
            ColumnData::I64(out)
        }
        DataType::Boolean => ColumnData::Bool(
            array
                .as_boolean_opt()
                .ok_or_else(unsupported)?
                .values()
                .iter()
                .collect(),
        ),
        DataType::Utf8 => strings(array.as_string_opt::<i32>().ok_or_else(unsupported)?.iter()),
        DataType::LargeUtf8 => {
            strings(array.as_string_opt::<i64>().ok_or_else(unsupported)?.iter())
        }
        DataType::Utf8View => strings(array.as_string_view_opt().ok_or_else(unsupported)?.iter()),
        DataType::Struct(_) if level == 0 => {
            decode_image(array.as_struct_opt().ok_or_else(unsupported)?)
                .ok_or_else(unsupported)??
        }
        _ => return Err(unsupported()),
    };
    Ok((data, data_type))
}

fn strings<'a>(values: impl Iterator<Item = Option<&'a str>>) -> ColumnData {
    // Nulls were rejected before.
    ColumnData::String(values.map(|s| s.unwrap_or_default().to_owned()).collect())
}

/// Decodes a Hugging Face `Image` struct; `None` if the struct has no binary `bytes` field.
fn decode_image(array: &StructArray) -> Option<std::result::Result<ColumnData, DecodeError>> {
    let bytes = array.column_by_name("bytes")?;
    check_nulls(bytes.as_ref(), 1).err().map(Err).or_else(|| {
        let blobs: Option<Vec<Vec<u8>>> = match bytes.data_type() {
            DataType::Binary => bytes
                .as_binary_opt::<i32>()
                .map(|b| b.iter().map(|v| v.unwrap_or_default().to_vec()).collect()),
            DataType::LargeBinary => bytes
                .as_binary_opt::<i64>()
                .map(|b| b.iter().map(|v| v.unwrap_or_default().to_vec()).collect()),
            DataType::BinaryView => bytes
                .as_binary_view_opt()
                .map(|b| b.iter().map(|v| v.unwrap_or_default().to_vec()).collect()),
            _ => None,
        };
        blobs.map(|b| Ok(ColumnData::Image(b)))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow_array::builder::{
        FixedSizeListBuilder, Float32Builder, LargeListBuilder, ListBuilder,
    };

    fn f32_list_rows(rows: &[&[f32]]) -> ArrayRef {
        let mut builder = ListBuilder::new(Float32Builder::new());
        for row in rows {
            builder.values().append_slice(row);
            builder.append(true);
        }
        Arc::new(builder.finish())
    }

    #[test]
    fn nested_fixed_size_lists_round_trip() {
        let feature = FeatureSpec::new(DType::Float32, [2, 3, 2]);
        let values: Vec<f32> = (0..24).map(|v| v as f32).collect();
        let array = encode_column(&ColumnData::F32(values.clone()), &feature).unwrap();
        assert_eq!(array.len(), 2);
        let decoded = decode_column(array.as_ref(), Some(&[2, 3, 2])).unwrap();
        assert_eq!(decoded.dims, vec![2, 3, 2]);
        assert_eq!(decoded.data, ColumnData::F32(values));
        // One level too few or too many is a type mismatch, a wrong length a shape mismatch.
        assert!(matches!(
            decode_column(array.as_ref(), Some(&[2, 3])),
            Err(DecodeError::Unsupported(_))
        ));
        assert_eq!(
            decode_column(array.as_ref(), Some(&[2, 4, 2])).unwrap_err(),
            DecodeError::Shape {
                row: 0,
                level: 1,
                found: 3
            }
        );
    }

    #[test]
    fn variable_and_large_lists_are_accepted_when_uniform() {
        let array = f32_list_rows(&[&[1.0, 2.0], &[3.0, 4.0], &[5.0, 6.0]]);
        let sliced = array.slice(1, 2);
        let decoded = decode_column(sliced.as_ref(), Some(&[2])).unwrap();
        assert_eq!(decoded.data, ColumnData::F32(vec![3.0, 4.0, 5.0, 6.0]));
        let mut large = LargeListBuilder::new(Float32Builder::new());
        large.values().append_slice(&[1.0, 2.0]);
        large.append(true);
        let large: ArrayRef = Arc::new(large.finish());
        assert_eq!(decode_column(large.as_ref(), None).unwrap().dims, vec![2]);
        let ragged = f32_list_rows(&[&[1.0, 2.0], &[3.0, 4.0], &[5.0]]);
        assert_eq!(
            decode_column(ragged.as_ref(), Some(&[2])).unwrap_err(),
            DecodeError::Shape {
                row: 2,
                level: 0,
                found: 1
            }
        );
        assert_eq!(
            decode_column(ragged.as_ref(), None).unwrap_err(),
            DecodeError::Shape {
                row: 2,
                level: 0,
                found: 1
            }
        );
    }

    #[test]
    fn nulls_are_reported_by_frame_row() {
        let mut builder = FixedSizeListBuilder::new(Float32Builder::new(), 2);
        builder.values().append_slice(&[1.0, 2.0]);
        builder.append(true);
        builder.values().append_value(3.0);
        builder.values().append_null();
        builder.append(true);
        let array: ArrayRef = Arc::new(builder.finish());
        assert_eq!(
            decode_column(array.as_ref(), Some(&[2])).unwrap_err(),
            DecodeError::Null { row: 1 }
        );
    }

    #[test]
    fn scalars_narrow_ints_and_images_decode() {
        let ints: ArrayRef = Arc::new(arrow_array::Int32Array::from(vec![1, -2]));
        let decoded = decode_column(ints.as_ref(), Some(&[1])).unwrap();
        assert_eq!(
            (decoded.data, decoded.dims, decoded.leaf),
            (ColumnData::I64(vec![1, -2]), vec![], DataType::Int32)
        );
        let image = encode_column(
            &ColumnData::Image(vec![vec![1, 2], vec![3]]),
            &FeatureSpec::new(DType::Image, [1, 1, 3]),
        )
        .unwrap();
        let decoded = decode_column(image.as_ref(), None).unwrap();
        assert_eq!(decoded.data, ColumnData::Image(vec![vec![1, 2], vec![3]]));
        let scalar: ArrayRef = Arc::new(Float32Array::from(vec![1.0]));
        assert!(matches!(
            decode_column(scalar.as_ref(), Some(&[2])),
            Err(DecodeError::Unsupported(_))
        ));
    }

    #[test]
    fn hf_metadata_describes_sequences_and_images() {
        assert_eq!(
            hf_feature(&FeatureSpec::new(DType::Float32, [2])),
            json!({"feature": {"dtype": "float32", "_type": "Value"}, "length": 2, "_type": "Sequence"})
        );
        assert_eq!(
            hf_feature(&FeatureSpec::new(DType::Bool, [1])),
            json!({"dtype": "bool", "_type": "Value"})
        );
        assert_eq!(
            hf_feature(&FeatureSpec::new(DType::Image, [4, 4, 3])),
            json!({"_type": "Image"})
        );
    }

    #[test]
    fn missing_and_garbage_files_are_errors_not_panics() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("none.parquet");
        assert!(matches!(
            read_parquet(&missing),
            Err(DataError::MissingFile { .. })
        ));
        let garbage = dir.path().join("garbage.parquet");
        std::fs::write(&garbage, b"PAR1 this is not parquet PAR1").unwrap();
        let err = read_parquet(&garbage).unwrap_err();
        assert!(matches!(err, DataError::Parquet { size: 29, .. }), "{err}");
    }
}
