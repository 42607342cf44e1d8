//! Bounded echoes of a peer's values in errors and log lines.
//!
//! An error that quotes what a client sent (a field value, an id, a key, a
//! map name) helps the client fix it, but a hostile client's megabyte-long
//! value must not become a megabyte-long reply or log line. Everything that
//! quotes a peer's text goes through this module: [`Echo`] for a value
//! navd's own code quotes, [`clip_message`] for a message written by another
//! crate's parser (serde_json, YAML, image decoders) that may quote one.

use std::fmt;

/// The most characters of a peer's value that an error or log line quotes.
pub const ECHO_MAX_CHARS: usize = 64;

/// The most characters of a parser's message that an error carries, after
/// each quoted span in it was cut to [`ECHO_MAX_CHARS`].
pub const MESSAGE_MAX_CHARS: usize = 512;

/// A peer's value as an error or a log line quotes it: in double quotes with
/// Rust's escapes (so a newline cannot forge a log line), and past
/// [`ECHO_MAX_CHARS`] characters cut, with `…` and the full length:
/// `"abc"`, or `"xxxx"… (1048576 bytes)`.
#[derive(Clone, Copy)]
pub struct Echo<'a>(pub &'a str);

impl fmt::Display for Echo<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0.char_indices().nth(ECHO_MAX_CHARS) {
            None => write!(f, "{:?}", self.0),
            Some((cut, _)) => write!(f, "{:?}… ({} bytes)", &self.0[..cut], self.0.len()),
        }
    }
}

impl fmt::Debug for Echo<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

/// [`Echo`] as a string.
pub fn echo(value: &str) -> String {
    Echo(value).to_string()
}

/// A parser's message with every span it quotes (between `"…"`, with `\`
/// escapes, or between backticks) cut to [`ECHO_MAX_CHARS`] characters
/// followed by `…` and the span's length, and the whole cut to
/// [`MESSAGE_MAX_CHARS`] characters: serde's "unknown variant `…`" and
/// "invalid type: string \"…\"" quote the peer's value in full.
pub fn clip_message(message: &str) -> String {
    let mut out = String::with_capacity(message.len().min(MESSAGE_MAX_CHARS + 32));
    let mut chars = message.chars();
    while let Some(c) = chars.next() {
        out.push(c);
        if c != '"' && c != '`' {
            continue;
        }
        // A quoted span: copy up to ECHO_MAX_CHARS of it, count the rest.
        let (mut kept, mut len, mut closed) = (0, 0, false);
        while let Some(d) = chars.next() {
            if d == c {
                closed = true;
                break;
            }
            let escaped = if c == '"' && d == '\\' { chars.next() } else { None };
            len += 1;
            if kept < ECHO_MAX_CHARS {
                out.push(d);
                out.extend(escaped);
                kept += 1;
            }
        }
        if closed {
            out.push(c);
        }
        if len > kept {
            out.push_str(&format!("… ({len} characters)"));
        }
        if out.chars().nth(MESSAGE_MAX_CHARS).is_some() {
            break;
        }
    }
    match out.char_indices().nth(MESSAGE_MAX_CHARS) {
        Some((cut, _)) => {
            out.truncate(cut);
            out.push('…');
            out
        }
        None => out,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_short_value_is_quoted_whole_and_escaped() {
        assert_eq!(echo("bb1"), r#""bb1""#);
        assert_eq!(echo("a\nb"), r#""a\nb""#);
        assert_eq!(
            echo(&"x".repeat(ECHO_MAX_CHARS)),
            format!("\"{}\"", "x".repeat(64))
        );
    }

    #[test]
    fn a_long_value_is_cut_with_its_length() {
        let big = "é".repeat(1 << 20);
        let e = echo(&big);
        assert_eq!(e, format!("\"{}\"… (2097152 bytes)", "é".repeat(ECHO_MAX_CHARS)));
    }

    #[test]
    fn a_message_keeps_short_spans_and_cuts_long_ones() {
        let m = "unknown variant `pt`, expected `point` or `patrol` at line 1 column 9";
        assert_eq!(clip_message(m), m);
        let big = format!(
            "unknown variant `{}`, expected `point` or `patrol`",
            "x".repeat(1 << 20)
        );
        let clipped = clip_message(&big);
        assert_eq!(
            clipped,
            format!(
                "unknown variant `{}`… (1048576 characters), expected `point` or `patrol`",
                "x".repeat(64)
            )
        );
        let quoted = format!(
            "invalid type: string \"{}\\\"{}\", expected u32",
            "a".repeat(70),
            "b".repeat(10)
        );
        assert_eq!(
            clip_message(&quoted),
            format!(
                "invalid type: string \"{}\"… (81 characters), expected u32",
                "a".repeat(64)
            )
        );
    }

    #[test]
    fn a_message_of_many_spans_is_cut_as_a_whole() {
        let m = "`a`".repeat(1 << 18);
        let clipped = clip_message(&m);
        assert_eq!(clipped.chars().count(), MESSAGE_MAX_CHARS + 1);
        assert!(clipped.ends_with('…'));
        let unclosed = format!("`{}", "y".repeat(1000));
        assert_eq!(
            clip_message(&unclosed),
            format!("`{}… (1000 characters)", "y".repeat(64))
        );
    }
}
