//! Small conversions between domain values and SQLite columns.
//!
//! Enumerations are stored as the text of their JSON form (`"edge_to_edge"`, `"2a"`), so the
//! database, JSON files and exports spell every value the same way and the CHECK constraints
//! in `migrations/` can list them.

use serde::de::DeserializeOwned;
use serde::Serialize;

/// `Ok(None)` for "no row", other errors unchanged.
pub(crate) fn optional<T>(result: rusqlite::Result<T>) -> rusqlite::Result<Option<T>> {
    match result {
        Ok(value) => Ok(Some(value)),
        Err(rusqlite::Error::QueryReturnedNoRows) => Ok(None),
        Err(error) => Err(error),
    }
}

/// The JSON text of an enumeration value without quotes (`MaskVentilationGrade::Easy` → `easy`).
pub(crate) fn enum_text<T: Serialize>(value: &T) -> String {
    match serde_json::to_value(value) {
        Ok(serde_json::Value::String(text)) => text,
        Ok(other) => other.to_string(),
        Err(error) => format!("<unserialisable: {error}>"),
    }
}

pub(crate) fn opt_enum_text<T: Serialize>(value: &Option<T>) -> Option<String> {
    value.as_ref().map(enum_text)
}

/// Why a stored value could not be read back, with the column it came from.
#[derive(Debug, thiserror::Error)]
#[error("column {column} holds {value:?}: {reason}")]
pub(crate) struct BadColumn {
    column: &'static str,
    value: String,
    reason: String,
}

fn conversion_error(
    index: usize,
    column: &'static str,
    value: &str,
    reason: impl ToString,
) -> rusqlite::Error {
    rusqlite::Error::FromSqlConversionFailure(
        index,
        rusqlite::types::Type::Text,
        Box::new(BadColumn {
            column,
            value: value.chars().take(200).collect(),
            reason: reason.to_string(),
        }),
    )
}

/// Reads an enumeration stored by [`enum_text`] (a JSON string) at `index`.
pub(crate) fn enum_column<T: DeserializeOwned>(
    row: &rusqlite::Row<'_>,
    index: usize,
    column: &'static str,
) -> rusqlite::Result<T> {
    let text: String = row.get(index)?;
    serde_json::from_value(serde_json::Value::String(text.clone()))
        .map_err(|error| conversion_error(index, column, &text, error))
}

pub(crate) fn opt_enum_column<T: DeserializeOwned>(
    row: &rusqlite::Row<'_>,
    index: usize,
    column: &'static str,
) -> rusqlite::Result<Option<T>> {
    let text: Option<String> = row.get(index)?;
    text.map(|text| {
        serde_json::from_value(serde_json::Value::String(text.clone()))
            .map_err(|error| conversion_error(index, column, &text, error))
    })
    .transpose()
}

/// Reads an integer-coded enumeration (e.g. the Mallampati class 1–4) through its JSON form.
pub(crate) fn opt_int_enum_column<T: DeserializeOwned>(
    row: &rusqlite::Row<'_>,
    index: usize,
    column: &'static str,
) -> rusqlite::Result<Option<T>> {
    let number: Option<i64> = row.get(index)?;
    number
        .map(|number| {
            serde_json::from_value(serde_json::Value::from(number))
                .map_err(|error| conversion_error(index, column, &number.to_string(), error))
        })
        .transpose()
}

/// Reads a JSON document column into `T`.
pub(crate) fn json_column<T: DeserializeOwned>(
    row: &rusqlite::Row<'_>,
    index: usize,
    column: &'static str,
) -> rusqlite::Result<T> {
    let text: String = row.get(index)?;
    serde_json::from_str(&text).map_err(|error| conversion_error(index, column, &text, error))
}

pub(crate) fn opt_json_column<T: DeserializeOwned>(
    row: &rusqlite::Row<'_>,
    index: usize,
    column: &'static str,
) -> rusqlite::Result<Option<T>> {
    let text: Option<String> = row.get(index)?;
    text.map(|text| {
        serde_json::from_str(&text).map_err(|error| conversion_error(index, column, &text, error))
    })
    .transpose()
}

/// Reads a `YYYY-MM-DD` date column.
pub(crate) fn opt_date_column(
    row: &rusqlite::Row<'_>,
    index: usize,
    column: &'static str,
) -> rusqlite::Result<Option<chrono::NaiveDate>> {
    let text: Option<String> = row.get(index)?;
    text.map(|text| {
        chrono::NaiveDate::parse_from_str(&text, "%Y-%m-%d")
            .map_err(|error| conversion_error(index, column, &text, error))
    })
    .transpose()
}

pub(crate) fn date_column(
    row: &rusqlite::Row<'_>,
    index: usize,
    column: &'static str,
) -> rusqlite::Result<chrono::NaiveDate> {
    let text: String = row.get(index)?;
    chrono::NaiveDate::parse_from_str(&text, "%Y-%m-%d")
        .map_err(|error| conversion_error(index, column, &text, error))
}

/// Reads a non-negative integer column into `u32` (counts, years).
pub(crate) fn opt_u32_column(
    row: &rusqlite::Row<'_>,
    index: usize,
    column: &'static str,
) -> rusqlite::Result<Option<u32>> {
    let number: Option<i64> = row.get(index)?;
    number
        .map(|number| {
            u32::try_from(number)
                .map_err(|error| conversion_error(index, column, &number.to_string(), error))
        })
        .transpose()
}

/// JSON text of a serialisable value, for JSON columns and audit entries.
pub(crate) fn to_json<T: Serialize>(field: &str, value: &T) -> Result<String, super::StoreError> {
    serde_json::to_string(value).map_err(|error| super::StoreError::Invalid {
        field: field.to_owned(),
        reason: error.to_string(),
    })
}
