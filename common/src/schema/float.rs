//! Reading back floats that JSON could not hold: serde_json writes NaN and ±∞ as `null`, so a
//! field that may be non-finite reads `null` back as NaN.

use serde::{Deserialize, Deserializer};

/// An `f64` that is `null` in JSON when it was not finite.
pub fn nan_if_null<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// A list of `f64`, each `null` in JSON when it was not finite.
pub fn nan_if_null_vec<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    Ok(Vec::<Option<f64>>::deserialize(d)?
        .into_iter()
        .map(|v| v.unwrap_or(f64::NAN))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Deserialize)]
    struct T {
        #[serde(deserialize_with = "nan_if_null")]
        x: f64,
        #[serde(deserialize_with = "nan_if_null_vec")]
        v: Vec<f64>,
    }

    #[test]
    fn null_reads_as_nan_and_numbers_as_themselves() {
        let t: T = serde_json::from_str(r#"{"x": null, "v": [1.5, null]}"#).unwrap();
        assert!(t.x.is_nan() && t.v[0] == 1.5 && t.v[1].is_nan());
        let t: T = serde_json::from_str(r#"{"x": 2, "v": []}"#).unwrap();
        assert_eq!(t.x, 2.0);
        // What serde_json writes for a NaN is what this reads.
        let back = serde_json::to_string(&serde_json::json!({"x": f64::NAN, "v": [f64::INFINITY]}));
        let t: T = serde_json::from_str(&back.unwrap()).unwrap();
        assert!(t.x.is_nan() && t.v[0].is_nan());
    }
}
