//! What the CLI prints for an error: the message and its causes on one line, each
//! cause once (an I/O error whose text is already in the message is not repeated),
//! with control characters escaped so that file content cannot reach the terminal
//! as escape sequences.

pub use sparsevol::core::error::escape_controls as escape;

/// The one-line message of `e`: `msg: cause: cause`, skipping a cause whose text
/// the line already holds.
pub fn render(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if line.contains(&text) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&text);
    }
    escape(&line)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn os_text_once_and_controls_escaped() {
        let io = std::io::Error::from_raw_os_error(28);
        let os = io.to_string();
        let e = anyhow::Error::new(io).context(format!("x.png: {os}"));
        let line = render(&e);
        assert_eq!(line.matches(&os).count(), 1, "{line}");
        let e = anyhow::anyhow!("bad header `\u{1b}[31mred\u{7}`");
        let line = render(&e);
        assert!(!line.chars().any(char::is_control), "{line:?}");
        assert!(line.contains("\\u{1b}[31mred"), "{line}");
    }
}
