//! Tokens of the pbrt-v4 scene format: quoted strings, `[`, `]`, numbers and bare words,
//! each with its line; `#` starts a comment that runs to the end of the line.

use super::PbrtError;
use std::path::Path;

#[derive(Clone, Debug, PartialEq)]
pub enum Tok {
    Str(String),
    Num(f64),
    Word(String),
    Open,
    Close,
}

#[derive(Clone, Debug)]
pub struct Token {
    pub tok: Tok,
    pub line: usize,
}

pub fn tokenize(path: &Path, text: &str) -> Result<Vec<Token>, PbrtError> {
    let mut out = Vec::new();
    let b = text.as_bytes();
    let mut i = 0;
    let mut line = 1;
    while i < b.len() {
        let c = b[i];
        match c {
            b'\n' => {
                line += 1;
                i += 1;
            }
            b' ' | b'\t' | b'\r' => i += 1,
            b'#' => {
                while i < b.len() && b[i] != b'\n' {
                    i += 1;
                }
            }
            b'[' => {
                out.push(Token {
                    tok: Tok::Open,
                    line,
                });
                i += 1;
            }
            b']' => {
                out.push(Token {
                    tok: Tok::Close,
                    line,
                });
                i += 1;
            }
            b'"' => {
                let start_line = line;
                let mut s = String::new();
                i += 1;
                loop {
                    if i >= b.len() {
                        return Err(PbrtError::syntax(path, start_line, "unterminated string"));
                    }
                    match b[i] {
                        b'"' => {
                            i += 1;
                            break;
                        }
                        b'\n' => {
                            return Err(PbrtError::syntax(
                                path,
                                start_line,
                                "unterminated string (a newline inside quotes)",
                            ));
                        }
                        b'\\' if i + 1 < b.len() => {
                            match b[i + 1] {
                                b'n' => s.push('\n'),
                                b't' => s.push('\t'),
                                b'r' => s.push('\r'),
                                b'b' => s.push('\u{8}'),
                                b'f' => s.push('\u{c}'),
                                // An escaped newline continues the string on the next
                                // line, and is counted as one.
                                b'\n' => {
                                    s.push('\n');
                                    line += 1;
                                }
                                o if o.is_ascii() => s.push(o as char),
                                // An escaped multi-byte character is that character.
                                o => {
                                    let n = utf8_len(o).min(b.len() - i - 1);
                                    s.push_str(&text[i + 1..i + 1 + n]);
                                    i += n - 1;
                                }
                            }
                            i += 2;
                        }
                        _ => {
                            // Copy a whole UTF-8 character.
                            let ch_len = utf8_len(b[i]);
                            s.push_str(&text[i..(i + ch_len).min(b.len())]);
                            i += ch_len;
                        }
                    }
                }
                out.push(Token {
                    tok: Tok::Str(s),
                    line: start_line,
                });
            }
            _ => {
                let start = i;
                while i < b.len()
                    && !matches!(
                        b[i],
                        b' ' | b'\t' | b'\r' | b'\n' | b'[' | b']' | b'"' | b'#'
                    )
                {
                    i += 1;
                }
                let w = &text[start..i];
                let first = w.as_bytes()[0];
                if first.is_ascii_digit() || first == b'-' || first == b'+' || first == b'.' {
                    let v: f64 = w.parse().map_err(|_| {
                        PbrtError::syntax(path, line, format!("`{w}` is not a number"))
                    })?;
                    if !v.is_finite() {
                        return Err(PbrtError::syntax(
                            path,
                            line,
                            format!("`{w}` is not a finite number"),
                        ));
                    }
                    out.push(Token {
                        tok: Tok::Num(v),
                        line,
                    });
                } else if w.eq_ignore_ascii_case("nan")
                    || w.eq_ignore_ascii_case("inf")
                    || w.eq_ignore_ascii_case("infinity")
                {
                    return Err(PbrtError::syntax(
                        path,
                        line,
                        format!("`{w}` is not a finite number"),
                    ));
                } else {
                    out.push(Token {
                        tok: Tok::Word(w.to_string()),
                        line,
                    });
                }
            }
        }
    }
    Ok(out)
}

fn utf8_len(first: u8) -> usize {
    match first {
        0x00..=0x7f => 1,
        0xc0..=0xdf => 2,
        0xe0..=0xef => 3,
        _ => 4,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_and_lines() {
        let t = tokenize(
            Path::new("a.pbrt"),
            "Shape \"sphere\" # c\n \"float radius\" [ 2.5 ]\n",
        )
        .unwrap();
        assert_eq!(t[0].tok, Tok::Word("Shape".into()));
        assert_eq!(t[1].tok, Tok::Str("sphere".into()));
        assert_eq!(t[2].line, 2);
        assert_eq!(t[4].tok, Tok::Num(2.5));
    }

    #[test]
    fn an_escaped_newline_in_a_string_is_counted() {
        let t = tokenize(
            Path::new("a.pbrt"),
            "Shape \"sph\\\nere\" \"a\\tb\\\\\"\n[ 1 ]",
        )
        .unwrap();
        assert_eq!(t[1].tok, Tok::Str("sph\nere".into()));
        assert_eq!(t[1].line, 1, "a string's line is where it starts");
        assert_eq!(t[2].tok, Tok::Str("a\tb\\".into()));
        assert_eq!(t[2].line, 2);
        assert_eq!(t[3].line, 3);
        let e = tokenize(Path::new("a.pbrt"), "\"a\\\nb\"\n\nScale 1 2x 1")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("a.pbrt:4:"), "{e}");
    }

    #[test]
    fn non_finite_and_bad_numbers_are_errors() {
        assert!(tokenize(Path::new("a.pbrt"), "Scale 1 nan 1").is_err());
        assert!(tokenize(Path::new("a.pbrt"), "Scale 1 -inf 1").is_err());
        let e = tokenize(Path::new("a.pbrt"), "\n\nScale 1 2x 1")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("a.pbrt:3:"), "{e}");
    }
}
