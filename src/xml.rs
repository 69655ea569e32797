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

#[cfg(test)]
mod tests {
    #[test]
    fn escaped_text_reads_back_as_written() {
        let text = r#"width 6.2 mm < 8.0 mm & "tilt" > 75 'deg'"#;
        let mut doc = String::from("<t a=\"");
        super::push_escaped(&mut doc, text);
        doc.push_str("\">");
        super::push_escaped(&mut doc, text);
        doc.push_str("</t>");
        let parsed = roxmltree::Document::parse(&doc).unwrap();
        let root = parsed.root_element();
        assert_eq!(root.text(), Some(text));
        assert_eq!(root.attribute("a"), Some(text));
    }
}
