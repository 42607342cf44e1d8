//! Reading map YAML into typed documents, with errors that name the field.
//!
//! serde-saphyr parses without panicking and within budgets (nesting depth,
//! node and alias counts), which matters because maps may arrive over the
//! network; serde_path_to_error adds the path of the field that failed.

use serde::de::DeserializeOwned;

use super::MapError;

/// Map files are a few kilobytes; refuse anything absurd before parsing.
const MAX_YAML_BYTES: usize = 1 << 24;

/// Parses `text` (from `file`) as one YAML document of type `T`.
pub(crate) fn parse<T: DeserializeOwned>(file: &str, text: &str) -> Result<T, MapError> {
    if text.len() > MAX_YAML_BYTES {
        return Err(MapError::Yaml {
            file: file.to_owned(),
            field: None,
            message: format!("larger than {MAX_YAML_BYTES} bytes"),
        });
    }
    let mut path = String::new();
    let options = serde_saphyr::options! { with_snippet: false };
    serde_saphyr::with_deserializer_from_str_with_options(text, options, |de| {
        serde_path_to_error::deserialize(de).map_err(|e| {
            path = e.path().to_string();
            e.into_inner()
        })
    })
    .map_err(|e| MapError::Yaml {
        file: file.to_owned(),
        field: field_of(&path),
        message: e.to_string(),
    })
}

/// The field a serde path points at, if any: the root (`.`) and unknown
/// segments (`?`, past a syntax error) name nothing.
fn field_of(path: &str) -> Option<String> {
    let known: Vec<&str> = path
        .split('.')
        .take_while(|s| !s.is_empty() && *s != "?")
        .collect();
    (!known.is_empty()).then(|| known.join("."))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_of_drops_root_and_unknown_segments() {
        assert_eq!(field_of("."), None);
        assert_eq!(field_of(""), None);
        assert_eq!(field_of("?"), None);
        assert_eq!(field_of("bounds.?"), Some("bounds".into()));
        assert_eq!(
            field_of("obstacles[1].circle.radius"),
            Some("obstacles[1].circle.radius".into())
        );
    }
}
