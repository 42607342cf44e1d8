//! The finiteness check: walks any serializable value and names the first
//! float that is NaN or infinite.
//!
//! A serializer rather than hand-written checks per message, so a field added
//! later cannot be forgotten. Two reasons the check is needed although JSON
//! has no NaN: serde_json *writes* a non-finite float as `null`, which the
//! receiver would then reject as bad JSON with no hint of the cause; and a
//! message decoded by other means than this crate's decoder may carry one.

use std::fmt;

use serde::ser::{self, Serialize};

/// The path of the first non-finite float in `value` (`samples[3].x.pos`), if any.
pub(crate) fn first_non_finite<T: Serialize + ?Sized>(value: &T) -> Option<String> {
    let mut path = String::new();
    match value.serialize(Walker { path: &mut path }) {
        Ok(()) => None,
        Err(Stop::NonFinite(p)) => Some(p.trim_start_matches('.').to_owned()),
        // A value that cannot be serialized will fail again, with a better
        // message, when it is encoded; the walk has nothing to add.
        Err(Stop::Custom(_)) => None,
    }
}

#[derive(Debug)]
enum Stop {
    NonFinite(String),
    Custom(String),
}

impl fmt::Display for Stop {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Stop::NonFinite(p) => write!(f, "non-finite number at {p}"),
            Stop::Custom(m) => f.write_str(m),
        }
    }
}

impl std::error::Error for Stop {}

impl ser::Error for Stop {
    fn custom<T: fmt::Display>(msg: T) -> Self {
        Stop::Custom(msg.to_string())
    }
}

struct Walker<'a> {
    path: &'a mut String,
}

impl<'a> Walker<'a> {
    fn float(self, v: f64) -> Result<(), Stop> {
        if v.is_finite() {
            Ok(())
        } else {
            Err(Stop::NonFinite(self.path.clone()))
        }
    }

    fn compound(self, segment: Option<&str>) -> Compound<'a> {
        let base = self.path.len();
        if let Some(s) = segment {
            self.path.push('.');
            self.path.push_str(s);
        }
        Compound {
            path: self.path,
            base,
            index: 0,
            key: String::new(),
        }
    }
}

/// Visits `value` with `segment` appended to the path, then restores the path.
fn visit<T: Serialize + ?Sized>(
    path: &mut String,
    segment: fmt::Arguments<'_>,
    value: &T,
) -> Result<(), Stop> {
    let len = path.len();
    fmt::Write::write_fmt(path, segment).expect("writing to a String cannot fail");
    let r = value.serialize(Walker { path: &mut *path });
    path.truncate(len);
    r
}

struct Compound<'a> {
    path: &'a mut String,
    base: usize,
    index: usize,
    key: String,
}

impl Compound<'_> {
    fn element<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Stop> {
        let i = self.index;
        self.index += 1;
        visit(self.path, format_args!("[{i}]"), value)
    }

    fn field<T: Serialize + ?Sized>(&mut self, key: &str, value: &T) -> Result<(), Stop> {
        visit(self.path, format_args!(".{key}"), value)
    }

    fn end(self) -> Result<(), Stop> {
        self.path.truncate(self.base);
        Ok(())
    }
}

impl<'a> ser::Serializer for Walker<'a> {
    type Ok = ();
    type Error = Stop;
    type SerializeSeq = Compound<'a>;
    type SerializeTuple = Compound<'a>;
    type SerializeTupleStruct = Compound<'a>;
    type SerializeTupleVariant = Compound<'a>;
    type SerializeMap = Compound<'a>;
    type SerializeStruct = Compound<'a>;
    type SerializeStructVariant = Compound<'a>;

    fn serialize_f64(self, v: f64) -> Result<(), Stop> {
        self.float(v)
    }
    fn serialize_f32(self, v: f32) -> Result<(), Stop> {
        self.float(f64::from(v))
    }
    fn serialize_bool(self, _: bool) -> Result<(), Stop> {
        Ok(())
    }
    fn serialize_i8(self, _: i8) -> Result<(), Stop> {
        Ok(())
    }
    fn serialize_i16(self, _: i16) -> Result<(), Stop> {
        Ok(())
    }
    fn serialize_i32(self, _: i32) -> Result<(), Stop> {
        Ok(())
    }
    fn serialize_i64(self, _: i64) -> Result<(), Stop> {
        Ok(())
    }
    fn serialize_u8(self, _: u8) -> Result<(), Stop> {
        Ok(())
    }
    fn serialize_u16(self, _: u16) -> Result<(), Stop> {
        Ok(())
    }
    fn serialize_u32(self, _: u32) -> Result<(), Stop> {
        Ok(())
    }
    fn serialize_u64(self, _: u64) -> Result<(), Stop> {
        Ok(())
    }
    fn serialize_char(self, _: char) -> Result<(), Stop> {
        Ok(())
    }
    fn serialize_str(self, _: &str) -> Result<(), Stop> {
        Ok(())
    }
    fn serialize_bytes(self, _: &[u8]) -> Result<(), Stop> {
        Ok(())
    }
    fn serialize_none(self) -> Result<(), Stop> {
        Ok(())
    }
    fn serialize_some<T: Serialize + ?Sized>(self, value: &T) -> Result<(), Stop> {
        value.serialize(self)
    }
    fn serialize_unit(self) -> Result<(), Stop> {
        Ok(())
    }
    fn serialize_unit_struct(self, _: &'static str) -> Result<(), Stop> {
        Ok(())
    }
    fn serialize_unit_variant(self, _: &'static str, _: u32, _: &'static str) -> Result<(), Stop> {
        Ok(())
    }
    fn serialize_newtype_struct<T: Serialize + ?Sized>(self, _: &'static str, value: &T) -> Result<(), Stop> {
        value.serialize(self)
    }
    fn serialize_newtype_variant<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        value: &T,
    ) -> Result<(), Stop> {
        visit(self.path, format_args!(".{variant}"), value)
    }
    fn serialize_seq(self, _: Option<usize>) -> Result<Compound<'a>, Stop> {
        Ok(self.compound(None))
    }
    fn serialize_tuple(self, _: usize) -> Result<Compound<'a>, Stop> {
        Ok(self.compound(None))
    }
    fn serialize_tuple_struct(self, _: &'static str, _: usize) -> Result<Compound<'a>, Stop> {
        Ok(self.compound(None))
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        _: usize,
    ) -> Result<Compound<'a>, Stop> {
        Ok(self.compound(Some(variant)))
    }
    fn serialize_map(self, _: Option<usize>) -> Result<Compound<'a>, Stop> {
        Ok(self.compound(None))
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> Result<Compound<'a>, Stop> {
        Ok(self.compound(None))
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        _: usize,
    ) -> Result<Compound<'a>, Stop> {
        Ok(self.compound(Some(variant)))
    }
}

macro_rules! sequence_like {
    ($($trait:ident :: $method:ident),*) => {$(
        impl ser::$trait for Compound<'_> {
            type Ok = ();
            type Error = Stop;
            fn $method<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Stop> {
                self.element(value)
            }
            fn end(self) -> Result<(), Stop> {
                Compound::end(self)
            }
        }
    )*};
}

sequence_like!(
    SerializeSeq::serialize_element,
    SerializeTuple::serialize_element,
    SerializeTupleStruct::serialize_field,
    SerializeTupleVariant::serialize_field
);

macro_rules! struct_like {
    ($($trait:ident),*) => {$(
        impl ser::$trait for Compound<'_> {
            type Ok = ();
            type Error = Stop;
            fn serialize_field<T: Serialize + ?Sized>(&mut self, key: &'static str, value: &T) -> Result<(), Stop> {
                self.field(key, value)
            }
            fn end(self) -> Result<(), Stop> {
                Compound::end(self)
            }
        }
    )*};
}

struct_like!(SerializeStruct, SerializeStructVariant);

impl ser::SerializeMap for Compound<'_> {
    type Ok = ();
    type Error = Stop;

    fn serialize_key<T: Serialize + ?Sized>(&mut self, key: &T) -> Result<(), Stop> {
        // Keys of gracenav messages are strings (struct fields flattened
        // through a map, enum tags); anything else is named by its JSON text.
        self.key = match serde_json::to_value(key) {
            Ok(serde_json::Value::String(s)) => s,
            Ok(other) => other.to_string(),
            Err(e) => return Err(Stop::Custom(e.to_string())),
        };
        Ok(())
    }

    fn serialize_value<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Stop> {
        let key = std::mem::take(&mut self.key);
        self.field(&key, value)
    }

    fn end(self) -> Result<(), Stop> {
        Compound::end(self)
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use serde::Serialize;

    use super::first_non_finite;

    #[derive(Serialize)]
    struct Axis {
        pos: f64,
        vel: f32,
    }

    #[derive(Serialize)]
    enum Shape {
        Tuple(f64, f64),
        Named { r: f64 },
        Wrapped(Axis),
    }

    #[derive(Serialize)]
    struct Outer {
        name: String,
        axes: Vec<Axis>,
        maybe: Option<f64>,
        #[serde(flatten)]
        extra: BTreeMap<String, f64>,
        shape: Shape,
    }

    fn outer() -> Outer {
        Outer {
            name: "n".into(),
            axes: vec![Axis { pos: 1.0, vel: 2.0 }, Axis { pos: 3.0, vel: 4.0 }],
            maybe: Some(0.5),
            extra: BTreeMap::from([("k".to_owned(), 1.0)]),
            shape: Shape::Tuple(1.0, 2.0),
        }
    }

    #[test]
    fn finite_values_pass() {
        assert_eq!(first_non_finite(&outer()), None);
        assert_eq!(first_non_finite(&[1.0, -0.0, f64::MAX, f64::MIN_POSITIVE]), None);
    }

    #[test]
    fn the_path_names_the_non_finite_float() {
        let mut o = outer();
        o.axes[1].pos = f64::NAN;
        assert_eq!(first_non_finite(&o).as_deref(), Some("axes[1].pos"));

        let mut o = outer();
        o.axes[0].vel = f32::INFINITY;
        assert_eq!(first_non_finite(&o).as_deref(), Some("axes[0].vel"));

        let mut o = outer();
        o.maybe = Some(f64::NEG_INFINITY);
        assert_eq!(first_non_finite(&o).as_deref(), Some("maybe"));

        let mut o = outer();
        o.extra.insert("z".into(), f64::NAN);
        assert_eq!(first_non_finite(&o).as_deref(), Some("z"));

        let mut o = outer();
        o.shape = Shape::Tuple(0.0, f64::NAN);
        assert_eq!(first_non_finite(&o).as_deref(), Some("shape.Tuple[1]"));

        let mut o = outer();
        o.shape = Shape::Named { r: f64::NAN };
        assert_eq!(first_non_finite(&o).as_deref(), Some("shape.Named.r"));

        let mut o = outer();
        o.shape = Shape::Wrapped(Axis {
            pos: f64::NAN,
            vel: 0.0,
        });
        assert_eq!(first_non_finite(&o).as_deref(), Some("shape.Wrapped.pos"));
    }
}
