//! Times on the command line: `--at TIME` as POSIX seconds (what the
//! protocol's `start.at` carries), and POSIX seconds back as text.
//!
//! `TIME` is one of
//! - RFC 3339 with a zone: `2026-12-14T18:00:00Z`, `2026-12-14T19:00:00+01:00`
//!   (a space may stand for the `T`, fractions of a second are kept);
//! - relative to now: `+90s`, `+5m`, `+1h30m` (humantime's units);
//! - POSIX seconds: `1797271200`, `1797271200.5`.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// The hint every `--at` error ends with.
const FORMS: &str = "give RFC 3339 with a zone (2026-12-14T18:00:00Z), +90s / +5m / +1h30m from now, \
                     or POSIX seconds";

/// `--at TIME` as POSIX seconds, relative forms counted from now.
pub fn parse_at(s: &str) -> Result<f64, String> {
    parse_at_from(s, now())
}

/// [`parse_at`] with `now` given (POSIX s), for tests.
fn parse_at_from(s: &str, now: f64) -> Result<f64, String> {
    let s = s.trim();
    let at = if let Some(rest) = s.strip_prefix('+') {
        let d = humantime::parse_duration(rest).map_err(|e| format!("{s:?}: {e}; {FORMS}"))?;
        now + d.as_secs_f64()
    } else if s.bytes().all(|b| b.is_ascii_digit() || b == b'.') && !s.is_empty() {
        s.parse::<f64>().map_err(|e| format!("{s:?}: {e}; {FORMS}"))?
    } else if looks_like_a_date(s) {
        parse_rfc3339(s).map_err(|e| format!("{s:?}: {e}; {FORMS}"))?
    } else {
        return Err(format!("{s:?} is not a time; {FORMS}"));
    };
    if at.is_finite() {
        Ok(at)
    } else {
        Err(format!("{s:?} is too far in the future; {FORMS}"))
    }
}

/// Whether `s` starts as a date does, `YYYY-`.
fn looks_like_a_date(s: &str) -> bool {
    let b = s.as_bytes();
    b.len() > 4 && b[..4].iter().all(u8::is_ascii_digit) && b[4] == b'-'
}

/// An RFC 3339 timestamp with a `Z` or `±HH:MM` zone, as POSIX seconds.
/// humantime reads the UTC part; the offset is taken off here, since
/// humantime reads only UTC and would silently misread other zones.
fn parse_rfc3339(s: &str) -> Result<f64, String> {
    let (local, offset) = split_zone(s)?;
    let utc = humantime::parse_rfc3339_weak(local).map_err(|e| e.to_string())?;
    let secs = utc
        .duration_since(UNIX_EPOCH)
        .map_err(|_| "before 1970".to_owned())?
        .as_secs_f64();
    Ok(secs - offset)
}

/// The timestamp without its zone, and the zone's offset from UTC (s).
fn split_zone(s: &str) -> Result<(&str, f64), String> {
    if let Some(local) = s.strip_suffix(['Z', 'z']) {
        return Ok((local, 0.0));
    }
    let zone_at = s.len().saturating_sub(6);
    let (local, zone) = s.split_at_checked(zone_at).ok_or("no time zone")?;
    let b = zone.as_bytes();
    let sign = match b.first() {
        Some(b'+') => 1.0,
        Some(b'-') => -1.0,
        _ => return Err("no time zone: end it with Z (UTC) or an offset like +01:00".to_owned()),
    };
    let digits = |r: std::ops::Range<usize>| zone.get(r).and_then(|d| d.parse::<u8>().ok());
    match (digits(1..3), b.get(3), digits(4..6)) {
        (Some(h), Some(b':'), Some(m)) if h < 24 && m < 60 => {
            Ok((local, sign * (f64::from(h) * 3600.0 + f64::from(m) * 60.0)))
        }
        _ => Err(format!("{zone:?} is not a zone offset like +01:00")),
    }
}

/// Now, as POSIX seconds.
pub fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// POSIX seconds as RFC 3339 UTC to the second, e.g. `2026-12-14T18:00:00Z`.
pub fn format_time(posix: f64) -> String {
    let t = UNIX_EPOCH + Duration::try_from_secs_f64(posix.max(0.0)).unwrap_or_default();
    humantime::format_rfc3339_seconds(t).to_string()
}

/// The UTC time of day of `posix`, to the second: `18:00:00`.
pub fn clock(posix: f64) -> String {
    format_time(posix)[11..19].to_owned()
}

/// How far `posix` lies from now, for people: `in 1h 30m`, `now`, `5s ago`;
/// to the second under two minutes, else to the minute.
pub fn from_now(posix: f64) -> String {
    let delta = posix - now();
    let span = |secs: f64| {
        let unit = if secs < 120.0 { 1.0 } else { 60.0 };
        let whole = Duration::from_secs(((secs / unit).round() * unit) as u64);
        humantime::format_duration(whole).to_string()
    };
    match delta.round() {
        d if d > 0.0 => format!("in {}", span(delta)),
        d if d < 0.0 => format!("{} ago", span(-delta)),
        _ => "now".to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const NOW: f64 = 1_797_271_200.0; // 2026-12-14T18:00:00Z

    #[test]
    fn every_form_of_at_is_read() {
        let at = |s| parse_at_from(s, NOW);
        assert_eq!(at("2026-12-14T18:00:00Z"), Ok(NOW));
        assert_eq!(at("2026-12-14 18:00:00.5Z"), Ok(NOW + 0.5));
        assert_eq!(at("2026-12-14T19:30:00+01:30"), Ok(NOW));
        assert_eq!(at("2026-12-14T17:00:00-01:00"), Ok(NOW));
        assert_eq!(at("+90s"), Ok(NOW + 90.0));
        assert_eq!(at("+5m"), Ok(NOW + 300.0));
        assert_eq!(at("+1h30m"), Ok(NOW + 5400.0));
        assert_eq!(at("1797271200.25"), Ok(NOW + 0.25));
    }

    #[test]
    fn bad_times_say_which_forms_work() {
        for bad in [
            "2026-12-14T18:00:00",
            "2026-12-14T18:00:00+1",
            "2026-12-14T18:00:00+25:00",
            "2026-13-14T18:00:00Z",
            "tomorrow",
            "+soon",
            "-5m",
            "",
        ] {
            let e = parse_at_from(bad, NOW).unwrap_err();
            assert!(e.contains("RFC 3339") && e.contains("+5m"), "{bad}: {e}");
        }
        assert!(parse_at_from("2026-12-14T18:00:00", NOW)
            .unwrap_err()
            .contains("Z (UTC)"));
        assert!(parse_at_from("soon", NOW)
            .unwrap_err()
            .starts_with("\"soon\" is not a time;"));
    }

    #[test]
    fn times_print_as_utc_and_relative() {
        assert_eq!(format_time(NOW), "2026-12-14T18:00:00Z");
        assert_eq!(clock(NOW + 61.7), "18:01:01");
        assert_eq!(from_now(now() + 5400.0), "in 1h 30m");
        assert_eq!(from_now(now() + 599.6), "in 10m");
        assert_eq!(from_now(now() - 61.0), "1m 1s ago");
    }
}
