//! The router's routes read from its source: a small tokenizer of the `.route("PATH",
//! METHOD(handler)...)` calls in `src/http/*.rs`. It stands in until the crate lists the
//! routes it mounts; [`super::mounted_routes`] is the one caller.

/// Every (METHOD, path) the router registers, read from the `.route("PATH", ...)` calls
/// in `src/http/*.rs`, in file order; panics on a call it cannot read or a route
/// registered twice.
pub fn routes() -> Vec<(String, String)> {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/src/http");
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("read {dir}: {e}"))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "rs"))
        .collect();
    files.sort();
    let mut out: Vec<(String, String)> = Vec::new();
    for file in files {
        let src = strip_comments(&std::fs::read_to_string(&file).unwrap());
        let name = file.display();
        let mut from = 0;
        while let Some(pos) = src[from..].find(".route(") {
            let start = from + pos + ".route(".len();
            let end = closing_paren(src.as_bytes(), start);
            let args = src[start..end - 1].trim();
            let rest = args
                .strip_prefix('"')
                .unwrap_or_else(|| panic!("{name}: route path is not a literal: {args:?}"));
            let close = rest.find('"').unwrap();
            let path = rest[..close].to_string();
            let expr = rest[close + 1..]
                .trim_start()
                .strip_prefix(',')
                .unwrap_or_else(|| panic!("{name}: cannot parse .route({args})"))
                .trim()
                .trim_end_matches(',')
                .trim();
            let methods = chain_methods(expr);
            assert!(!methods.is_empty(), "{name}: no method in .route({args})");
            for m in methods {
                let route = (m, path.clone());
                assert!(
                    !out.contains(&route),
                    "{name}: {} {} registered twice",
                    route.0,
                    route.1
                );
                out.push(route);
            }
            from = end;
        }
    }
    out
}

/// Removes `//` and `/* */` comments, keeping string and char literals intact.
pub fn strip_comments(src: &str) -> String {
    let b: Vec<char> = src.chars().collect();
    let mut out = String::with_capacity(src.len());
    let mut i = 0;
    while i < b.len() {
        let c = b[i];
        if c == '"' {
            // A string literal (raw strings are not used around routes).
            out.push(c);
            i += 1;
            while i < b.len() {
                out.push(b[i]);
                if b[i] == '\\' && i + 1 < b.len() {
                    out.push(b[i + 1]);
                    i += 2;
                    continue;
                }
                i += 1;
                if b[i - 1] == '"' {
                    break;
                }
            }
        } else if c == '\'' && i + 2 < b.len() && (b[i + 2] == '\'' || b[i + 1] == '\\') {
            // A char literal such as '"' or '\''.
            let end = if b[i + 1] == '\\' {
                (i + 2..b.len())
                    .find(|&j| b[j] == '\'')
                    .unwrap_or(b.len() - 1)
            } else {
                i + 2
            };
            out.extend(&b[i..=end]);
            i = end + 1;
        } else if c == '/' && b.get(i + 1) == Some(&'/') {
            while i < b.len() && b[i] != '\n' {
                i += 1;
            }
        } else if c == '/' && b.get(i + 1) == Some(&'*') {
            i += 2;
            while i + 1 < b.len() && !(b[i] == '*' && b[i + 1] == '/') {
                i += 1;
            }
            i += 2;
        } else {
            out.push(c);
            i += 1;
        }
    }
    out
}

/// The index just past the `)` that closes the `(` just before `start`. Works on bytes:
/// the delimiters are ASCII, so UTF-8 text elsewhere does not matter.
fn closing_paren(s: &[u8], start: usize) -> usize {
    let mut depth = 1;
    let mut i = start;
    let mut in_str = false;
    while i < s.len() {
        let c = s[i];
        if in_str {
            if c == b'\\' {
                i += 1;
            } else if c == b'"' {
                in_str = false;
            }
        } else if c == b'"' {
            in_str = true;
        } else if c == b'(' {
            depth += 1;
        } else if c == b')' {
            depth -= 1;
            if depth == 0 {
                return i + 1;
            }
        }
        i += 1;
    }
    panic!("unbalanced parentheses in router source");
}

/// The HTTP methods of a method-router expression such as `get(list).post(upload)` or
/// `axum::routing::get(show)\n.delete(remove)`: the functions called at depth 0 (only the
/// last `::` segment of a path counts).
pub fn chain_methods(expr: &str) -> Vec<String> {
    const KNOWN: [&str; 7] = ["get", "post", "put", "delete", "patch", "head", "options"];
    let s = expr.as_bytes();
    let mut out = Vec::new();
    let mut ident = String::new();
    let mut i = 0;
    while i < s.len() {
        let c = s[i];
        if c.is_ascii_alphanumeric() || c == b'_' {
            ident.push(c as char);
            i += 1;
        } else if c == b'(' {
            let name = std::mem::take(&mut ident);
            assert!(
                KNOWN.contains(&name.as_str()),
                "unsupported routing function `{name}` in {expr:?}; extend this parser"
            );
            out.push(name.to_ascii_uppercase());
            i = closing_paren(s, i + 1);
        } else if c == b':' || c == b'.' || c.is_ascii_whitespace() {
            ident.clear();
            i += 1;
        } else {
            panic!("unexpected {:?} in method router {expr:?}", c as char);
        }
    }
    out
}
