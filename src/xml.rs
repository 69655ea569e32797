//! XML text escaping, shared by the URDF re-serialiser (`robot::urdf`) and the SVG picture of a
//! detection (`perception::svg`).

/// Appends `s` to `out` with the five XML specials escaped, for element text and attribute
/// values.
pub(crate) fn push_escaped(out: &mut String, s: &str) {
    for ch in s.chars() {
        match ch {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c => out.push(c),
        }
    }
}
