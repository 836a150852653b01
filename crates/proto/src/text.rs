//! A peer's strings as they may be printed. Worker names, scene names, failure messages:
//! each is data, never markup, wherever it is shown (a log line, `status`, a terminal).

/// Characters that act on a terminal or a line-based format: control characters, the
/// Unicode line and paragraph separators, and the bidirectional overrides and isolates.
pub fn unprintable(c: char) -> bool {
    c.is_control()
        || matches!(c, '\u{2028}' | '\u{2029}' | '\u{202a}'..='\u{202e}' | '\u{2066}'..='\u{2069}')
}

/// `s` with every [`unprintable`] character written as its escape (`\n`, `\u{1b}`), cut to
/// at most `max` bytes on a character boundary (an ellipsis marks the cut).
pub fn printable(s: &str, max: usize) -> String {
    let mut out = String::with_capacity(s.len().min(max) + 4);
    for c in s.chars() {
        let escaped: String = if unprintable(c) {
            c.escape_default().collect()
        } else {
            c.to_string()
        };
        if out.len() + escaped.len() > max {
            out.push('…');
            break;
        }
        out.push_str(&escaped);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_characters_are_escaped_and_the_cut_falls_on_a_boundary() {
        assert_eq!(printable("plain name", 64), "plain name");
        assert_eq!(printable("a\nb\u{1b}[31m", 64), "a\\nb\\u{1b}[31m");
        assert_eq!(printable("x\u{202e}y", 64), "x\\u{202e}y");
        assert_eq!(printable("ééé", 3), "é…");
        assert_eq!(printable("ab\n", 3), "ab…");
        assert!(!printable("\r\n\t\u{7f}\u{85}", 100)
            .chars()
            .any(unprintable));
    }
}
