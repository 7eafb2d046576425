//! Text that came from outside (agents, clients) made safe to log and to show: control
//! characters out, length bounded; and the one rule for ids the API accepts.

/// Longest text an agent or client may put into a log line or a visitor's error.
pub const MAX_FOREIGN_TEXT: usize = 300;

/// `s` with control characters (newlines included, so no forged log lines) replaced by a
/// space and cut to `max_chars` characters (with `…` when cut).
pub fn clean_text(s: &str, max_chars: usize) -> String {
    let mut out = String::with_capacity(s.len().min(max_chars * 4));
    for (n, c) in s.chars().enumerate() {
        if n == max_chars {
            out.push('…');
            break;
        }
        // Bidi overrides can reorder what an operator reads; treat them as control text too.
        let bidi = matches!(c, '\u{202A}'..='\u{202E}' | '\u{2066}'..='\u{2069}');
        out.push(if c.is_control() || bidi { ' ' } else { c });
    }
    out
}

/// A robot id as the API accepts it: 1–64 ASCII letters, digits, `-` or `_`.
pub fn valid_robot_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= 64
        && id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_characters_never_survive() {
        assert_eq!(clean_text("a\nb\r\x1b[31mc", 100), "a b  [31mc");
        assert_eq!(clean_text("abcdef", 3), "abc…");
        assert_eq!(clean_text("\u{202E}x", 10), " x");
        assert!(valid_robot_id("arm-1_b"));
        assert!(!valid_robot_id("<b>x</b>"));
        assert!(!valid_robot_id(""));
        assert!(!valid_robot_id(&"a".repeat(65)));
    }
}
