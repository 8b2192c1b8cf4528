//! JSON values flattened into column paths (`value.a.b`, `value.xs.0`), in the order of the
//! JSON text, for the CSV export.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt;

use serde::de::{DeserializeSeed, MapAccess, SeqAccess, Visitor};
use serde_json::Value;

// ---- flattening -----------------------------------------------------------------------------

/// Column name of a non-object top-level value.
pub(super) const ROOT: &str = "value";

fn key_path(prefix: &str, key: &str) -> String {
    if prefix.is_empty() {
        key.to_owned()
    } else {
        format!("{prefix}.{key}")
    }
}

fn index_path(prefix: &str, i: usize) -> String {
    let p = if prefix.is_empty() { ROOT } else { prefix };
    format!("{p}[{i}]")
}

fn leaf_path(prefix: &str) -> &str {
    if prefix.is_empty() { ROOT } else { prefix }
}

/// Flattens `v` into `(column, cell)` pairs: objects with `.`, arrays with `[i]`; `null` is an
/// empty cell, an empty object or array its JSON text, numbers as JSON prints them, strings
/// unquoted (CSV quoting comes later).
pub(super) fn flatten(v: &Value, prefix: &str, out: &mut Vec<(String, String)>) {
    match v {
        Value::Object(map) if !map.is_empty() => {
            for (k, x) in map {
                flatten(x, &key_path(prefix, k), out);
            }
        }
        Value::Array(items) if !items.is_empty() => {
            for (i, x) in items.iter().enumerate() {
                flatten(x, &index_path(prefix, i), out);
            }
        }
        Value::Null => out.push((leaf_path(prefix).to_owned(), String::new())),
        Value::String(s) => out.push((leaf_path(prefix).to_owned(), s.clone())),
        other => out.push((leaf_path(prefix).to_owned(), other.to_string())),
    }
}

/// Per topic, flattened field names in first-seen document order.
#[derive(Default)]
pub(super) struct FieldOrder {
    pub(super) topics: BTreeMap<String, Vec<String>>,
    seen: HashMap<String, HashSet<String>>,
}

impl FieldOrder {
    pub(super) fn note(&mut self, topic: &str, json: &[u8]) {
        let mut paths = Vec::new();
        let mut de = serde_json::Deserializer::from_slice(json);
        if (PathSeed {
            prefix: String::new(),
            out: &mut paths,
        })
        .deserialize(&mut de)
        .is_err()
        {
            return;
        }
        let seen = self.seen.entry(topic.to_owned()).or_default();
        let order = self.topics.entry(topic.to_owned()).or_default();
        for p in paths {
            if seen.insert(p.clone()) {
                order.push(p);
            }
        }
    }
}

/// Collects the flattened paths of a JSON document in document order (same rules as
/// [`flatten`]).
struct PathSeed<'a> {
    prefix: String,
    out: &'a mut Vec<String>,
}

impl<'de> DeserializeSeed<'de> for PathSeed<'_> {
    type Value = ();
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_any(self)
    }
}

impl PathSeed<'_> {
    fn leaf<E>(self) -> Result<(), E> {
        self.out.push(leaf_path(&self.prefix).to_owned());
        Ok(())
    }
}

impl<'de> Visitor<'de> for PathSeed<'_> {
    type Value = ();
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("any JSON value")
    }
    fn visit_bool<E: serde::de::Error>(self, _: bool) -> Result<(), E> {
        self.leaf()
    }
    fn visit_i64<E: serde::de::Error>(self, _: i64) -> Result<(), E> {
        self.leaf()
    }
    fn visit_u64<E: serde::de::Error>(self, _: u64) -> Result<(), E> {
        self.leaf()
    }
    fn visit_f64<E: serde::de::Error>(self, _: f64) -> Result<(), E> {
        self.leaf()
    }
    fn visit_str<E: serde::de::Error>(self, _: &str) -> Result<(), E> {
        self.leaf()
    }
    fn visit_unit<E: serde::de::Error>(self) -> Result<(), E> {
        self.leaf()
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        let mut i = 0;
        while seq
            .next_element_seed(PathSeed {
                prefix: index_path(&self.prefix, i),
                out: &mut *self.out,
            })?
            .is_some()
        {
            i += 1;
        }
        if i == 0 {
            self.out.push(leaf_path(&self.prefix).to_owned());
        }
        Ok(())
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let mut n = 0;
        while let Some(k) = map.next_key::<String>()? {
            map.next_value_seed(PathSeed {
                prefix: key_path(&self.prefix, &k),
                out: &mut *self.out,
            })?;
            n += 1;
        }
        if n == 0 {
            self.out.push(leaf_path(&self.prefix).to_owned());
        }
        Ok(())
    }
}
