//! The palette file: a header line and a payload line of JSON.
//!
//! ```text
//! {"format":"gracenav-palette","version":1,"params_hash":"…","payload_sha256":"…","build_seconds":…}
//! {"params":…,"policies":[…]}
//! ```
//!
//! `params_hash` is the SHA-256 of the format version, the crate version and
//! the canonical JSON of [`PaletteParams`]: a file built from other parameters
//! (or by another version of the algorithms) is stale. `payload_sha256` covers
//! the payload's exact bytes: a truncated or edited file is corrupt. Either is
//! reported as a [`CacheError`] and the caller rebuilds; nothing stale is used.
//!
//! This is the one part of the palette that touches the file system; the
//! decoding itself ([`decode`]) is pure.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::{Palette, PaletteParams};
use crate::primitive::{primitive_set, Repertoire};

/// Bump when the meaning of a palette changes without its parameters changing.
pub const FORMAT_VERSION: u32 = 3;
const FORMAT_NAME: &str = "gracenav-palette";

#[derive(Debug, Serialize, Deserialize)]
struct Header {
    format: String,
    version: u32,
    params_hash: String,
    payload_sha256: String,
    build_seconds: f64,
}

/// Why a palette file was not used.
#[derive(Debug, thiserror::Error)]
pub enum CacheError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// Not a palette file at all.
    #[error("{path}: not a gracenav palette file ({detail})")]
    NotAPalette {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        detail: String,
    },
    /// Written by another format version.
    #[error("{path}: palette format version {found}, this build reads version {expected}")]
    Version {
        /// The file.
        path: PathBuf,
        /// Its version.
        found: u32,
        /// Ours.
        expected: u32,
    },
    /// Built from other parameters.
    #[error("{path}: stale palette (built from parameters {found}, current parameters are {expected})")]
    Stale {
        /// The file.
        path: PathBuf,
        /// Its parameter hash.
        found: String,
        /// Ours.
        expected: String,
    },
    /// The payload does not match its checksum, or does not parse.
    #[error("{path}: corrupt palette ({detail})")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        detail: String,
    },
}

/// The hash that keys a palette file to its parameters and to the primitive
/// set Σ(d) they give: a build whose primitive set changed (a maneuver added,
/// a duration rule changed) reads an older file as stale.
pub fn params_hash(params: &PaletteParams) -> String {
    let canonical = serde_json::to_string(params).expect("parameters serialise");
    let set = serde_json::to_string(&primitive_set(&params.model, &params.primitives))
        .expect("primitives serialise");
    hex(&Sha256::digest(
        format!(
            "{FORMAT_NAME}/{FORMAT_VERSION}/{}/{canonical}/{set}",
            env!("CARGO_PKG_VERSION")
        )
        .as_bytes(),
    ))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The file's bytes for `palette`, built in `build_seconds`.
pub fn encode(palette: &Palette, build_seconds: f64) -> String {
    let payload = serde_json::to_string(palette).expect("a palette serialises");
    let header = Header {
        format: FORMAT_NAME.into(),
        version: FORMAT_VERSION,
        params_hash: params_hash(&palette.params),
        payload_sha256: hex(&Sha256::digest(payload.as_bytes())),
        build_seconds,
    };
    format!(
        "{}\n{payload}\n",
        serde_json::to_string(&header).expect("a header serialises")
    )
}

/// Decode a palette file's text, checking format, version, parameters and
/// checksum against `params`; returns the palette and its recorded build time.
pub fn decode(path: &Path, text: &str, params: &PaletteParams) -> Result<(Palette, f64), CacheError> {
    let not_a_palette = |detail: String| CacheError::NotAPalette {
        path: path.to_owned(),
        detail,
    };
    let corrupt = |detail: String| CacheError::Corrupt {
        path: path.to_owned(),
        detail,
    };
    let (header_line, rest) = text
        .split_once('\n')
        .ok_or_else(|| not_a_palette("no header line".into()))?;
    let header: Header =
        serde_json::from_str(header_line).map_err(|e| not_a_palette(format!("header: {e}")))?;
    if header.format != FORMAT_NAME {
        return Err(not_a_palette(format!("format {:?}", header.format)));
    }
    if header.version != FORMAT_VERSION {
        return Err(CacheError::Version {
            path: path.to_owned(),
            found: header.version,
            expected: FORMAT_VERSION,
        });
    }
    let expected = params_hash(params);
    if header.params_hash != expected {
        return Err(CacheError::Stale {
            path: path.to_owned(),
            found: header.params_hash,
            expected,
        });
    }
    let payload = rest.strip_suffix('\n').unwrap_or(rest);
    let digest = hex(&Sha256::digest(payload.as_bytes()));
    if digest != header.payload_sha256 {
        return Err(corrupt(format!(
            "payload checksum {digest} ≠ {}",
            header.payload_sha256
        )));
    }
    let palette: Palette = serde_json::from_str(payload).map_err(|e| corrupt(format!("payload: {e}")))?;
    if palette.params != *params {
        return Err(corrupt("payload parameters differ from the header's".into()));
    }
    Ok((palette, header.build_seconds))
}

/// Read the palette file at `path` for `params`.
pub fn load(path: &Path, params: &PaletteParams) -> Result<(Palette, f64), CacheError> {
    let text = std::fs::read_to_string(path).map_err(|source| CacheError::Io {
        path: path.to_owned(),
        source,
    })?;
    decode(path, &text, params)
}

/// Write the palette file atomically (a temporary file renamed over `path`),
/// so a concurrent reader sees the old file or the new one, never half.
pub fn save(path: &Path, palette: &Palette, build_seconds: f64) -> Result<(), CacheError> {
    let io = |source| CacheError::Io {
        path: path.to_owned(),
        source,
    };
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(io)?;
    // A uniquely named file per writer: navd instances started together on a
    // fresh machine all build and save the palette, each renaming its own.
    let mut tmp = tempfile::NamedTempFile::new_in(dir).map_err(io)?;
    tmp.write_all(encode(palette, build_seconds).as_bytes())
        .map_err(io)?;
    tmp.persist(path).map_err(|e| io(e.error))?;
    Ok(())
}

/// How [`load_or_build`] obtained its palette.
#[derive(Debug)]
pub enum Origin {
    /// Read from the file.
    Loaded,
    /// Built, because the file was missing, unusable (the error says why) or
    /// a rebuild was asked for.
    Built(Option<CacheError>),
}

/// The palette for `params` from `path` if it holds a valid one, else built
/// (timing the build with `clock`) and saved there. Returns the palette, the
/// seconds its build took, and where it came from.
pub fn load_or_build(
    path: &Path,
    params: &PaletteParams,
    rebuild: bool,
) -> Result<(Palette, f64, Origin), Box<dyn std::error::Error + Send + Sync>> {
    let why = if rebuild {
        None
    } else {
        match load(path, params) {
            Ok((palette, secs)) => return Ok((palette, secs, Origin::Loaded)),
            Err(CacheError::Io { source, .. }) if source.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => Some(e),
        }
    };
    let started = std::time::Instant::now();
    let palette = Palette::build(params)?;
    let secs = started.elapsed().as_secs_f64();
    save(path, &palette, secs)?;
    Ok((palette, secs, Origin::Built(why)))
}

/// The default palette file: `$GRACENAV_CACHE`, else
/// `$XDG_CACHE_HOME/gracenav/palette.json`, else `~/.cache/gracenav/palette.json`.
pub fn default_path() -> PathBuf {
    default_path_for(Repertoire::Graceful)
}

/// The default palette file of a palette of `repertoire`: [`default_path`]
/// for the graceful one, `palette-stop_and_go.json` beside it for the
/// stop-and-go baseline. Each has its own file, so building one never
/// replaces the other (a file of the other is stale, and would be rebuilt).
pub fn default_path_for(repertoire: Repertoire) -> PathBuf {
    let name = match repertoire {
        Repertoire::Graceful => "palette.json",
        Repertoire::StopAndGo => "palette-stop_and_go.json",
    };
    if let Some(p) = std::env::var_os("GRACENAV_CACHE") {
        return PathBuf::from(p).join(name);
    }
    let base = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(std::env::temp_dir);
    base.join("gracenav").join(name)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::palette::tests::palette;

    #[test]
    fn encoded_palette_decodes_to_the_same_palette() {
        let p = palette();
        let text = encode(p, 1.5);
        let (back, secs) = decode(Path::new("p.json"), &text, &p.params).unwrap();
        assert_eq!(&back, p);
        assert_eq!(secs, 1.5);
    }

    #[test]
    fn corrupted_payload_is_rejected_as_corrupt() {
        let p = palette();
        let text = encode(p, 1.0).replacen("\"duration\":", "\"duration\": ", 1);
        let err = decode(Path::new("p.json"), &text, &p.params).unwrap_err();
        assert!(matches!(err, CacheError::Corrupt { .. }), "{err}");
        assert!(err.to_string().contains("p.json: corrupt palette"), "{err}");
        let truncated = &encode(p, 1.0)[..2000];
        let err = decode(Path::new("p.json"), truncated, &p.params).unwrap_err();
        assert!(matches!(err, CacheError::Corrupt { .. }), "{err}");
    }

    /// One to three edits of `text`'s bytes: a cut, a dropped range, or a
    /// token spliced in (kept UTF-8: a palette file is read as text).
    fn mutated(text: String) -> impl proptest::strategy::Strategy<Value = String> {
        use proptest::prelude::*;
        const TOKENS: &[&str] = &[
            "",
            "0",
            "-1",
            "1e999",
            "null",
            "[",
            "]",
            "{",
            "}",
            "\"",
            ",",
            "\n",
            "NaN",
            "[[[[",
            "\\u0000",
            "9999999999999999999999999999999999999999",
        ];
        let n = text.len();
        let edit = (0..=n, 0..64usize, prop::sample::select(TOKENS), any::<bool>());
        prop::collection::vec(edit, 1..4).prop_map(move |edits| {
            let mut t = text.clone();
            for (at, len, token, cut) in edits {
                let a = (0..=at.min(t.len()))
                    .rev()
                    .find(|&i| t.is_char_boundary(i))
                    .unwrap_or(0);
                let b = (a..=(a + len).min(t.len()))
                    .rev()
                    .find(|&i| t.is_char_boundary(i))
                    .unwrap_or(a);
                if cut {
                    t.truncate(a);
                } else {
                    t.replace_range(a..b, token);
                }
            }
            t
        })
    }

    /// `text` with its header's checksum made to match its payload again:
    /// a file damaged on purpose, which the checksum does not catch.
    fn resealed(text: &str) -> String {
        let Some((header, payload)) = text.split_once('\n') else {
            return text.to_owned();
        };
        let Ok(mut header) = serde_json::from_str::<serde_json::Value>(header) else {
            return text.to_owned();
        };
        let body = payload.strip_suffix('\n').unwrap_or(payload);
        header["payload_sha256"] = hex(&Sha256::digest(body.as_bytes())).into();
        format!("{header}\n{payload}")
    }

    proptest::proptest! {
        // 64 cases unless PROPTEST_CASES says otherwise: each parses the
        // whole 660 kB palette file, about 70 ms here (4 s for the 64).
        #![proptest_config(proptest::test_runner::Config {
            cases: std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(64),
            failure_persistence: None,
            ..Default::default()
        })]

        /// The palette file is a fuzz target like the protocol's decoders:
        /// any damage, checksum resealed or not, is an error, never a panic.
        #[test]
        fn a_damaged_palette_file_is_an_error_not_a_panic(
            text in mutated(encode(palette(), 1.0)),
            reseal in proptest::prelude::any::<bool>(),
        ) {
            let text = if reseal { resealed(&text) } else { text };
            let p = palette();
            if let Err(e) = decode(Path::new("p.json"), &text, &p.params) {
                let shown = e.to_string();
                proptest::prop_assert!(shown.starts_with("p.json"), "{:.200}", shown);
            }
        }
    }

    #[test]
    fn palette_built_from_other_parameters_is_stale() {
        let p = palette();
        let text = encode(p, 1.0);
        let mut other = p.params;
        other.funnel.standard.goal_ratio = 0.4;
        let err = decode(Path::new("p.json"), &text, &other).unwrap_err();
        assert!(matches!(err, CacheError::Stale { .. }), "{err}");
    }

    #[test]
    fn other_format_versions_and_other_files_are_refused() {
        let p = palette();
        let text = encode(p, 1.0).replacen(
            &format!("\"version\":{FORMAT_VERSION}"),
            &format!("\"version\":{}", FORMAT_VERSION + 1),
            1,
        );
        let err = decode(Path::new("p.json"), &text, &p.params).unwrap_err();
        assert!(matches!(err, CacheError::Version { .. }), "{err}");
        let err = decode(Path::new("p.json"), "hello\nworld", &p.params).unwrap_err();
        assert!(matches!(err, CacheError::NotAPalette { .. }), "{err}");
    }

    #[test]
    fn a_stop_and_go_palette_has_its_own_default_file_and_a_graceful_one_is_stale_for_it() {
        let (graceful, stop) = (
            default_path_for(Repertoire::Graceful),
            default_path_for(Repertoire::StopAndGo),
        );
        assert_eq!(graceful, default_path());
        assert_ne!(graceful, stop);
        assert_eq!(graceful.parent(), stop.parent());
        let p = palette();
        let mut other = p.params;
        other.primitives.repertoire = Repertoire::StopAndGo;
        let err = decode(Path::new("p.json"), &encode(p, 1.0), &other).unwrap_err();
        assert!(matches!(err, CacheError::Stale { .. }), "{err}");
    }

    #[test]
    fn concurrent_saves_of_one_file_all_succeed() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("palette.json");
        std::thread::scope(|s| {
            let writers: Vec<_> = (0..4).map(|_| s.spawn(|| save(&path, palette(), 1.0))).collect();
            for w in writers {
                w.join().unwrap().unwrap();
            }
        });
        assert_eq!(&load(&path, &palette().params).unwrap().0, palette());
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            1,
            "no temporary file left behind"
        );
    }

    #[test]
    fn unusable_file_is_rebuilt_and_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("palette.json");
        let params = palette().params;
        std::fs::write(&path, encode(palette(), 1.0).replacen("hold", "h0ld", 1)).unwrap();
        let (built, _, origin) = load_or_build(&path, &params, false).unwrap();
        assert!(
            matches!(origin, Origin::Built(Some(CacheError::Corrupt { .. }))),
            "{origin:?}"
        );
        assert_eq!(&built, palette());
        let (loaded, _, origin) = load_or_build(&path, &params, false).unwrap();
        assert!(matches!(origin, Origin::Loaded));
        assert_eq!(loaded, built);
    }
}
