//! Reading numbers out of the CLI's statistics lines.

#![allow(dead_code)] // each test binary uses the part it needs

/// The number before `what` in `text` (`"5 packets written"` → 5).
pub fn count_before(text: &str, what: &str) -> u64 {
    let i = text
        .find(what)
        .unwrap_or_else(|| panic!("{what:?} in {text}"));
    text[..i]
        .trim_end()
        .rsplit(' ')
        .next()
        .and_then(|w| w.parse().ok())
        .unwrap_or_else(|| panic!("number before {what:?} in {text}"))
}
