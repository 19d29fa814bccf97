//! The values that cross between the shared queries and a backend's driver: [`Param`]s
//! bound to a statement and [`Row`]s read back, one type for every backend.

use crate::store::codec::StoredName;
use crate::store::{StoreError, StoreResult};

/// A value bound to a statement's `$N` placeholder. Integers are 64-bit (PostgreSQL's
/// `BIGINT`, SQLite's `INTEGER`). Flags are written as the literals `TRUE`/`FALSE`, which
/// both backends read (SQLite stores them as 1 and 0).
#[derive(Debug, Clone, Copy)]
pub(crate) enum Param<'a> {
    /// Text, or NULL.
    Text(Option<&'a str>),
    /// An integer.
    Int(i64),
    /// A double, or NULL.
    Real(Option<f64>),
    /// Bytes, or NULL.
    Blob(Option<&'a [u8]>),
}

impl<'a> Param<'a> {
    /// Text that is never NULL.
    pub(crate) fn text(s: &'a str) -> Self {
        Param::Text(Some(s))
    }

    /// A stored kind by its name.
    pub(crate) fn name(v: impl StoredName) -> Self {
        Param::Text(Some(v.name()))
    }

    /// A count or size (stored as a signed 64-bit integer).
    pub(crate) fn count(n: usize) -> Self {
        Param::Int(n as i64)
    }
}

/// A value read from a column.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Value {
    /// SQL NULL.
    Null,
    /// An integer (SQLite's flags too).
    Int(i64),
    /// A double.
    Real(f64),
    /// Text.
    Text(String),
    /// Bytes.
    Blob(Vec<u8>),
    /// A flag (PostgreSQL's `BOOLEAN`).
    Bool(bool),
}

/// One row of a result, its columns in the query's order. Reading a column as a type it
/// does not hold means the schema is not what the code expects: a corrupt record.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Row(pub Vec<Value>);

impl Row {
    fn at(&self, i: usize) -> StoreResult<&Value> {
        self.0
            .get(i)
            .ok_or_else(|| StoreError::Corrupt(format!("a row has no column {i}")))
    }

    fn wrong(&self, i: usize, what: &str) -> StoreError {
        StoreError::Corrupt(format!("column {i} holds {:?}, not {what}", self.0.get(i)))
    }

    /// Text that may be NULL.
    pub(crate) fn opt_str(&self, i: usize) -> StoreResult<Option<&str>> {
        match self.at(i)? {
            Value::Null => Ok(None),
            Value::Text(s) => Ok(Some(s)),
            _ => Err(self.wrong(i, "text")),
        }
    }

    /// Text.
    pub(crate) fn str(&self, i: usize) -> StoreResult<&str> {
        self.opt_str(i)?.ok_or_else(|| self.wrong(i, "text"))
    }

    /// Text, owned.
    pub(crate) fn string(&self, i: usize) -> StoreResult<String> {
        Ok(self.str(i)?.to_string())
    }

    /// Text that may be NULL, owned.
    pub(crate) fn opt_string(&self, i: usize) -> StoreResult<Option<String>> {
        Ok(self.opt_str(i)?.map(str::to_string))
    }

    /// A JSON document stored as text.
    pub(crate) fn json<T: serde::de::DeserializeOwned>(&self, i: usize) -> StoreResult<T> {
        Ok(serde_json::from_str(self.str(i)?)?)
    }

    /// A JSON document stored as text that may be NULL.
    pub(crate) fn opt_json<T: serde::de::DeserializeOwned>(
        &self,
        i: usize,
    ) -> StoreResult<Option<T>> {
        Ok(self.opt_str(i)?.map(serde_json::from_str).transpose()?)
    }

    /// A stored kind by its name.
    pub(crate) fn name<T: StoredName>(&self, i: usize) -> StoreResult<T> {
        T::from_name(self.str(i)?)
    }

    /// An integer.
    pub(crate) fn int(&self, i: usize) -> StoreResult<i64> {
        match self.at(i)? {
            Value::Int(n) => Ok(*n),
            _ => Err(self.wrong(i, "an integer")),
        }
    }

    /// A double that may be NULL.
    pub(crate) fn opt_real(&self, i: usize) -> StoreResult<Option<f64>> {
        match self.at(i)? {
            Value::Null => Ok(None),
            Value::Real(x) => Ok(Some(*x)),
            // A whole number in a column of doubles (as SQLite's drivers read it too).
            Value::Int(n) => Ok(Some(*n as f64)),
            _ => Err(self.wrong(i, "a double")),
        }
    }

    /// A double.
    pub(crate) fn real(&self, i: usize) -> StoreResult<f64> {
        self.opt_real(i)?.ok_or_else(|| self.wrong(i, "a double"))
    }

    /// A flag: PostgreSQL's `BOOLEAN` or SQLite's integer (nonzero is true).
    pub(crate) fn bool(&self, i: usize) -> StoreResult<bool> {
        match self.at(i)? {
            Value::Bool(b) => Ok(*b),
            Value::Int(n) => Ok(*n != 0),
            _ => Err(self.wrong(i, "a flag")),
        }
    }

    /// Bytes.
    pub(crate) fn blob(&self, i: usize) -> StoreResult<&[u8]> {
        match self.at(i)? {
            Value::Blob(b) => Ok(b),
            _ => Err(self.wrong(i, "bytes")),
        }
    }

    /// Bytes that may be NULL, moved out of the row.
    pub(crate) fn take_opt_blob(&mut self, i: usize) -> StoreResult<Option<Vec<u8>>> {
        match self.0.get_mut(i) {
            Some(Value::Null) => Ok(None),
            Some(Value::Blob(b)) => Ok(Some(std::mem::take(b))),
            _ => Err(self.wrong(i, "bytes")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_column_read_as_what_it_does_not_hold_is_corrupt() {
        let r = Row(vec![
            Value::Text("a".into()),
            Value::Null,
            Value::Int(0),
            Value::Bool(true),
        ]);
        assert_eq!(r.str(0).unwrap(), "a");
        assert_eq!(r.opt_str(1).unwrap(), None);
        assert!(!r.bool(2).unwrap());
        assert!(r.bool(3).unwrap());
        assert!(matches!(r.int(0), Err(StoreError::Corrupt(_))));
        assert!(matches!(r.str(1), Err(StoreError::Corrupt(_))));
        assert_eq!(r.real(2).unwrap(), 0.0, "a whole number read as a double");
        assert!(matches!(r.real(0), Err(StoreError::Corrupt(_))));
        assert!(matches!(r.int(4), Err(StoreError::Corrupt(_))));
    }
}
