//! Every message, one file per concern. Which key each travels on is in
//! [`keys`](crate::keys) and the README.
//!
//! - [`pose`]: executor → navd state reports.
//! - [`switch`]: navd → executor policies and reference samples.
//! - [`event`]: navd → clients task events.
//! - [`obstacle`]: obstacle sources → navd dynamic obstacles.
//! - [`task`]: task submit, cancel and status, and their replies.
//! - [`map`]: map get and put, and their replies.

pub mod event;
pub mod map;
pub mod obstacle;
pub mod pose;
pub mod switch;
pub mod task;

use schemars::Schema;

/// `v` as a whole number in `0..=max`, if it is one: JSON Schema's
/// `"type": "integer"` includes `1.0`, so an integer field accepts it
/// (but not `1.5`).
pub(crate) fn whole_number(v: f64, max: u64) -> Option<u64> {
    // `max as f64` may round up (u64::MAX to 2⁶⁴), hence the strict bound
    // then the integer check.
    let ok = v.is_finite() && v.fract() == 0.0 && v >= 0.0 && v < max as f64 + 1.0;
    let n = ok.then_some(v as u64)?;
    (n <= max).then_some(n)
}

/// A schemars transform for an enum whose object variants, like every
/// message, ignore unknown fields: schemars closes them
/// (`"additionalProperties": false`) where the decoder does not.
pub(crate) fn open_variants(schema: &mut Schema) {
    let variants = schema
        .get_mut("oneOf")
        .and_then(serde_json::Value::as_array_mut)
        .into_iter()
        .flatten();
    for variant in variants {
        if let Some(v) = variant.as_object_mut() {
            v.remove("additionalProperties");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::whole_number;

    #[test]
    fn whole_numbers_are_integral_floats_in_range() {
        assert_eq!(whole_number(1.0, 10), Some(1));
        assert_eq!(whole_number(0.0, 10), Some(0));
        assert_eq!(whole_number(-0.0, 10), Some(0));
        assert_eq!(whole_number(10.0, 10), Some(10));
        assert_eq!(whole_number(9007199254740992.0, u64::MAX), Some(1 << 53));
        for bad in [1.5, -1.0, 11.0, f64::NAN, f64::INFINITY, 1e300] {
            assert_eq!(whole_number(bad, 10), None, "{bad}");
        }
        assert_eq!(whole_number(18446744073709551616.0, u64::MAX), None);
        assert_eq!(whole_number(4294967296.0, u32::MAX.into()), None);
    }
}
