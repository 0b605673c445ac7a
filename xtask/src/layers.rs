//! `cargo xtask layers` (and a step of `cargo xtask test`): the layer rule
//! of ARCHITECTURE.md, checked. Every `crate::...` path in the library's
//! non-test code names a top-level module of the same or a lower layer, and
//! inside one top-level module the files do not name each other in a circle.
//! Comments, string literals and `#[cfg(test)]` modules are not read: tests
//! may use anything (a test of `io` builds its input with `synthetic`).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use crate::util::{root, Result};

/// The library's top-level modules, lowest layer first. A module may name
/// those before it, never those after it.
pub const LAYERS: &[&str] = &[
    "error",
    "limits",
    "parallel",
    "rng",
    "geometry",
    "io",
    "gpu",
    "estimators",
    "synthetic",
    "features",
    "sfm",
    "nerf",
    "mesh",
    "view",
    "session",
    "web",
];

pub fn run(args: &[String]) -> Result {
    if let Some(other) = args.first() {
        return Err(format!("layers: unknown option `{other}` (it takes none)"));
    }
    let problems = check(&root().join("src"))?;
    if problems.is_empty() {
        println!("layers: every use points down ({} layers), and no module's files form a circle", LAYERS.len());
        Ok(())
    } else {
        for problem in &problems {
            println!("layers: {problem}");
        }
        Err(format!("{} layer rule violation(s); see ARCHITECTURE.md", problems.len()))
    }
}

/// Every violation under `src`, one line each, in file order.
pub fn check(src: &Path) -> Result<Vec<String>> {
    let mut files = Vec::new();
    collect_rs(src, &mut files)?;
    files.sort();
    let mut problems = Vec::new();
    // Within each top-level module: file node -> the sibling nodes it names, with one place each.
    let mut inner: BTreeMap<String, BTreeMap<String, BTreeMap<String, String>>> = BTreeMap::new();
    for file in &files {
        let rel = file.strip_prefix(src).unwrap_or(file);
        let parts: Vec<String> = rel.iter().map(|p| p.to_string_lossy().trim_end_matches(".rs").to_string()).collect();
        let Some(top) = parts.first().cloned() else { continue };
        if top == "lib" || top == "bin" {
            continue;
        }
        let text = std::fs::read_to_string(file).map_err(|err| format!("reading {}: {err}", file.display()))?;
        let code = strip_tests(&strip_comments_and_strings(&text));
        let Some(rank) = LAYERS.iter().position(|layer| *layer == top) else {
            problems.push(format!(
                "{}: top-level module `{top}` has no layer in LAYERS (xtask/src/layers.rs)",
                rel.display()
            ));
            continue;
        };
        // The file's node inside its module: `mod` for src/X/mod.rs or src/X.rs, else the first part below X.
        let node = if parts.len() <= 1 || (parts.len() == 2 && parts[1] == "mod") {
            "mod".to_string()
        } else {
            parts[1].clone()
        };
        // How many `super::` hops lead to the module's root from this file.
        let depth_below_top = match parts.len() {
            0 | 1 => 0,
            n if parts[n - 1] == "mod" => n - 2,
            n => n - 1,
        };
        for (line, path) in crate_paths(&code, depth_below_top) {
            let place = format!("{}:{line}", rel.display());
            let path: Vec<String> = match path.first() {
                Some(first) if first == "super" => {
                    std::iter::once(top.clone()).chain(path[1..].iter().cloned()).collect()
                }
                Some(_) => path,
                None => continue,
            };
            let first = &path[0];
            if first == &top {
                if let Some(sibling) = path.get(1) {
                    if node != "mod" && sibling != &node && is_module_file(src, &top, sibling) {
                        inner
                            .entry(top.clone())
                            .or_default()
                            .entry(node.clone())
                            .or_default()
                            .entry(sibling.clone())
                            .or_insert(place);
                    }
                }
                continue;
            }
            match LAYERS.iter().position(|layer| layer == first) {
                Some(target) if target > rank => {
                    problems.push(format!("{place}: `{top}` names `crate::{first}`, a higher layer"))
                }
                _ => {}
            }
        }
    }
    for (top, graph) in &inner {
        for cycle in cycles(graph) {
            let places: Vec<String> =
                cycle.windows(2).map(|w| format!("{} -> {} ({})", w[0], w[1], graph[&w[0]][&w[1]])).collect();
            problems.push(format!("`{top}`'s files name each other in a circle: {}", places.join(", ")));
        }
    }
    Ok(problems)
}

fn collect_rs(dir: &Path, out: &mut Vec<PathBuf>) -> Result {
    for entry in std::fs::read_dir(dir).map_err(|err| format!("reading {}: {err}", dir.display()))? {
        let path = entry.map_err(|err| err.to_string())?.path();
        if path.is_dir() {
            collect_rs(&path, out)?;
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
    Ok(())
}

fn is_module_file(src: &Path, top: &str, name: &str) -> bool {
    src.join(top).join(format!("{name}.rs")).is_file() || src.join(top).join(name).join("mod.rs").is_file()
}

/// The text with comments removed and string and char literals emptied
/// (line breaks kept, so line numbers still match).
pub fn strip_comments_and_strings(text: &str) -> String {
    let chars: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        let next = chars.get(i + 1).copied();
        if c == '/' && next == Some('/') {
            while i < chars.len() && chars[i] != '\n' {
                i += 1;
            }
        } else if c == '/' && next == Some('*') {
            let mut depth = 0;
            while i < chars.len() {
                if chars[i] == '/' && chars.get(i + 1) == Some(&'*') {
                    depth += 1;
                    i += 2;
                } else if chars[i] == '*' && chars.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    if chars[i] == '\n' {
                        out.push('\n');
                    }
                    i += 1;
                }
            }
        } else if c == 'r'
            && (next == Some('"') || next == Some('#'))
            && !chars.get(i.wrapping_sub(1)).is_some_and(|p| p.is_alphanumeric() || *p == '_')
        {
            // A raw string r"..." or r#"..."#.
            let mut j = i + 1;
            let mut hashes = 0;
            while chars.get(j) == Some(&'#') {
                hashes += 1;
                j += 1;
            }
            if chars.get(j) != Some(&'"') {
                out.push(c);
                i += 1;
                continue;
            }
            j += 1;
            out.push_str("\"\"");
            while j < chars.len() {
                if chars[j] == '"' && (0..hashes).all(|h| chars.get(j + 1 + h) == Some(&'#')) {
                    j += 1 + hashes;
                    break;
                }
                if chars[j] == '\n' {
                    out.push('\n');
                }
                j += 1;
            }
            i = j;
        } else if c == '"' {
            out.push_str("\"\"");
            i += 1;
            while i < chars.len() && chars[i] != '"' {
                if chars[i] == '\\' {
                    i += 1;
                }
                if chars.get(i) == Some(&'\n') {
                    out.push('\n');
                }
                i += 1;
            }
            i += 1;
        } else if c == '\''
            && (chars.get(i + 2) == Some(&'\'')
                || (next == Some('\\') && chars[i..].iter().skip(2).take(10).any(|&c| c == '\'')))
        {
            // A char literal ('x' or an escape); lifetimes ('a) are left alone.
            let mut j = i + 1;
            if chars[j] == '\\' {
                j += 2;
                while j < chars.len() && chars[j] != '\'' {
                    j += 1;
                }
            } else {
                j += 1;
            }
            out.push_str("' '");
            i = j + 1;
        } else {
            out.push(c);
            i += 1;
        }
    }
    out
}

/// The code without `#[cfg(test)]` items (a `mod tests { .. }` block or a
/// single item up to its `;` or matching brace).
pub fn strip_tests(code: &str) -> String {
    let mut out = String::with_capacity(code.len());
    let mut rest = code;
    while let Some(at) = rest.find("#[cfg(test)]") {
        out.push_str(&rest[..at]);
        let after = &rest[at..];
        // Skip to the end of the item: the first `;` before any `{`, or the `{`'s matching `}`.
        let mut depth = 0usize;
        let mut end = after.len();
        for (k, ch) in after.char_indices().skip("#[cfg(test)]".len()) {
            match ch {
                '{' => depth += 1,
                '}' => {
                    depth = depth.saturating_sub(1);
                    if depth == 0 {
                        end = k + 1;
                        break;
                    }
                }
                ';' if depth == 0 => {
                    end = k + 1;
                    break;
                }
                _ => {}
            }
        }
        // Keep the line breaks of what was skipped.
        out.extend(after[..end].chars().filter(|&c| c == '\n'));
        rest = &after[end..];
    }
    out.push_str(rest);
    out
}

/// Every path into the crate, as its segments after `crate::`, with its
/// line: `crate::a::b`, each branch of `crate::{a::x, b}`, and `super::`
/// paths that climb out of the file's top-level module (`depth` is how many
/// `super::` reach that module's root).
pub fn crate_paths(code: &str, depth: usize) -> Vec<(usize, Vec<String>)> {
    let mut out = Vec::new();
    let bytes: Vec<char> = code.chars().collect();
    let line_of = |pos: usize| bytes[..pos].iter().filter(|&&c| c == '\n').count() + 1;
    let is_ident = |c: char| c.is_alphanumeric() || c == '_';
    let mut i = 0;
    while i < bytes.len() {
        let starts_word = i == 0 || !is_ident(bytes[i - 1]);
        let word_at =
            |w: &str, at: usize| bytes.len() >= at + w.len() && bytes[at..at + w.len()].iter().copied().eq(w.chars());
        if starts_word && word_at("crate::", i) {
            let (paths, end) = parse_tree(&bytes, i + "crate::".len());
            out.extend(paths.into_iter().map(|p| (line_of(i), p)));
            i = end;
        } else if starts_word && word_at("super::", i) {
            let mut j = i;
            let mut hops = 0;
            while word_at("super::", j) {
                hops += 1;
                j += "super::".len();
            }
            let (paths, end) = parse_tree(&bytes, j);
            // From src/X/Y.rs (depth 1) `super::` is X's root: that names X's
            // own items or a sibling of Y, written here as `X::...` with X
            // unknown to this function, so as `super` first. Climbing past
            // the module's root (hops > depth) names another top-level module.
            if hops == depth {
                out.extend(
                    paths.into_iter().map(|p| (line_of(i), std::iter::once("super".to_string()).chain(p).collect())),
                );
            } else if hops > depth {
                out.extend(paths.into_iter().map(|p| (line_of(i), p)));
            }
            i = end;
        } else {
            i += 1;
        }
    }
    out
}

/// Parses a use tree from `at` (`a::b::c`, `a::{b, c::d}`, `{a, b}`),
/// returning each full path's segments and the position after it.
fn parse_tree(chars: &[char], at: usize) -> (Vec<Vec<String>>, usize) {
    let is_ident = |c: char| c.is_alphanumeric() || c == '_';
    let mut prefix = Vec::new();
    let mut i = at;
    loop {
        while chars.get(i).is_some_and(|c| c.is_whitespace()) {
            i += 1;
        }
        if chars.get(i) == Some(&'{') {
            let mut paths = Vec::new();
            i += 1;
            loop {
                while chars.get(i).is_some_and(|c| c.is_whitespace() || *c == ',') {
                    i += 1;
                }
                match chars.get(i) {
                    None => break,
                    Some('}') => {
                        i += 1;
                        break;
                    }
                    _ => {
                        let (inner, end) = parse_tree(chars, i);
                        if end == i {
                            i += 1;
                            continue;
                        }
                        paths.extend(inner.into_iter().map(|p| prefix.iter().cloned().chain(p).collect()));
                        i = end;
                    }
                }
            }
            return (paths, i);
        }
        let start = i;
        while chars.get(i).is_some_and(|&c| is_ident(c)) {
            i += 1;
        }
        if i == start {
            return (if prefix.is_empty() { vec![] } else { vec![prefix] }, i);
        }
        prefix.push(chars[start..i].iter().collect());
        if chars.get(i) == Some(&':') && chars.get(i + 1) == Some(&':') {
            i += 2;
        } else {
            return (vec![prefix], i);
        }
    }
}

/// The elementary circles of a small directed graph, each written from its
/// smallest node and closed (a -> b -> a), each found once.
fn cycles(graph: &BTreeMap<String, BTreeMap<String, String>>) -> Vec<Vec<String>> {
    let mut found = BTreeSet::new();
    let mut out = Vec::new();
    for start in graph.keys() {
        let mut stack = vec![(start.clone(), vec![start.clone()])];
        while let Some((node, path)) = stack.pop() {
            for next in graph.get(&node).map(|edges| edges.keys().collect::<Vec<_>>()).unwrap_or_default() {
                if next == start {
                    let mut cycle = path.clone();
                    cycle.push(start.clone());
                    let mut key: Vec<String> = path.clone();
                    key.sort();
                    if found.insert(key) && path.iter().all(|n| n >= start) {
                        out.push(cycle);
                    }
                } else if !path.contains(next) && next > start {
                    let mut longer = path.clone();
                    longer.push(next.clone());
                    stack.push((next.clone(), longer));
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paths(code: &str, depth: usize) -> Vec<String> {
        crate_paths(&strip_tests(&strip_comments_and_strings(code)), depth)
            .into_iter()
            .map(|(_, p)| p.join("::"))
            .collect()
    }

    #[test]
    fn reads_plain_grouped_and_nested_uses() {
        assert_eq!(paths("use crate::io::ply::write;", 1), ["io::ply::write"]);
        assert_eq!(
            paths("use crate::{io::{ply, obj::Obj}, mesh::Mesh};", 1),
            ["io::ply", "io::obj::Obj", "mesh::Mesh"]
        );
        assert_eq!(paths("let m = crate::mesh::Mesh::default();", 1), ["mesh::Mesh::default"]);
        // `super::` inside src/X/Y.rs stays in X; `super::super::` leaves it.
        assert_eq!(paths("use super::pnp::Obs;", 1), ["super::pnp::Obs"]);
        assert!(paths("use super::Helper;", 2).is_empty(), "inside a nested module, super:: stays in the file's node");
        assert_eq!(paths("use super::super::io::Json;", 1), ["io::Json"]);
    }

    #[test]
    fn skips_comments_strings_and_tests() {
        let code = "// crate::web is named here\n/* crate::mesh */ let s = \"crate::view\"; let c = '{';\n#[cfg(test)]\nmod tests { use crate::synthetic::x; fn f() { let _ = '}'; } }\nuse crate::geometry::Camera;\n";
        assert_eq!(paths(code, 1), ["geometry::Camera"]);
        assert_eq!(crate_paths(&strip_tests(&strip_comments_and_strings(code)), 1)[0].0, 5, "line numbers are kept");
        assert_eq!(paths("fn f<'a>(x: &'a str) -> &'a str { crate::io::x(x) }", 1), ["io::x"]);
        assert_eq!(paths("let r = r#\"crate::web\"#; use crate::io::y;", 1), ["io::y"]);
    }

    #[test]
    fn finds_circles_once() {
        let mut graph: BTreeMap<String, BTreeMap<String, String>> = BTreeMap::new();
        let mut edge = |a: &str, b: &str| {
            graph.entry(a.into()).or_default().insert(b.into(), format!("{a}.rs:1"));
        };
        edge("p3p", "pnp");
        edge("pnp", "p3p");
        edge("scene", "trainer");
        edge("trainer", "weights");
        edge("weights", "scene");
        edge("field", "mlp");
        let found = cycles(&graph);
        assert_eq!(found, vec![vec!["p3p", "pnp", "p3p"], vec!["scene", "trainer", "weights", "scene"]]);
    }
}
