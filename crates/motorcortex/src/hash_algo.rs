// Shared by build.rs (through include!) and the library, so the hashes baked in at build time
// and the ones a test recomputes come from one implementation.

/// Removes `//` and `/* */` comments and string literals from protobuf source text.
pub fn strip_proto_source(src: &str) -> String {
    let mut out = String::with_capacity(src.len());
    let mut chars = src.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '/' if chars.peek() == Some(&'/') => {
                for n in chars.by_ref() {
                    if n == '\n' {
                        out.push('\n');
                        break;
                    }
                }
            }
            '/' if chars.peek() == Some(&'*') => {
                chars.next();
                let mut prev = ' ';
                for n in chars.by_ref() {
                    if prev == '*' && n == '/' {
                        break;
                    }
                    prev = n;
                }
            }
            '"' | '\'' => {
                let quote = c;
                let mut escaped = false;
                for n in chars.by_ref() {
                    if escaped {
                        escaped = false;
                    } else if n == '\\' {
                        escaped = true;
                    } else if n == quote {
                        break;
                    }
                }
            }
            _ => out.push(c),
        }
    }
    out
}

/// The 32-bit Motorcortex type hash of one definition's text, from its name to its closing
/// brace: MD5 of the text without whitespace, folded by XOR of the four big-endian words.
pub fn type_hash_of_definition(definition: &str) -> u32 {
    use md5::{Digest, Md5};
    let compact: String = definition.chars().filter(|c| !c.is_whitespace()).collect();
    let digest = Md5::digest(compact.as_bytes());
    digest
        .chunks_exact(4)
        .map(|w| u32::from_be_bytes([w[0], w[1], w[2], w[3]]))
        .fold(0, |acc, w| acc ^ w)
}

/// Every top-level `message NAME { ... }` of a proto file (nested messages are not supported;
/// a oneof's braces are part of its message) with its hash.
pub fn message_hashes(src: &str) -> Vec<(String, u32)> {
    let text = strip_proto_source(src);
    let mut found = Vec::new();
    let mut rest = text.as_str();
    while let Some(pos) = find_keyword(rest, "message") {
        let after = &rest[pos + "message".len()..];
        let Some(open) = after.find('{') else { break };
        let name = after[..open].trim().to_string();
        // The definition runs to the matching brace (oneofs nest braces).
        let mut depth = 0usize;
        let mut close = None;
        for (i, c) in after[open..].char_indices() {
            match c {
                '{' => depth += 1,
                '}' => {
                    depth -= 1;
                    if depth == 0 {
                        close = Some(i);
                        break;
                    }
                }
                _ => {}
            }
        }
        let Some(close) = close else { break };
        let body = &after[open..open + close + 1];
        found.push((name.clone(), type_hash_of_definition(&format!("{name}{body}"))));
        rest = &after[open + close + 1..];
    }
    found
}

fn find_keyword(hay: &str, kw: &str) -> Option<usize> {
    let bytes = hay.as_bytes();
    let mut from = 0;
    while let Some(i) = hay[from..].find(kw) {
        let at = from + i;
        let before_ok =
            at == 0 || !(bytes[at - 1].is_ascii_alphanumeric() || bytes[at - 1] == b'_');
        let end = at + kw.len();
        let after_ok = end < bytes.len() && bytes[end].is_ascii_whitespace();
        if before_ok && after_ok {
            return Some(at);
        }
        from = end;
    }
    None
}
