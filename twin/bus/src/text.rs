//! Text that came from outside (a unit name, a person's name, a refusal)
//! on its way to someone's screen: characters that do not show as
//! themselves either go (names kept by the twin) or are spelled out
//! (tables printed to a terminal).
//!
//! Two kinds do harm there: control characters (`Cc`: ESC starts the
//! terminal's escape sequences) and format characters (`Cf`: zero-width
//! spaces and joiners, and the bidirectional overrides and isolates that
//! reorder what follows, so `Ann\u{202e}nimda` reads as `Annadmin`). Line
//! and paragraph separators (U+2028, U+2029) break lines like a newline.

use std::borrow::Cow;

/// The format characters (general category `Cf`, Unicode 16), as
/// inclusive ranges.
const FORMAT: &[(char, char)] = &[
    ('\u{00AD}', '\u{00AD}'),
    ('\u{0600}', '\u{0605}'),
    ('\u{061C}', '\u{061C}'),
    ('\u{06DD}', '\u{06DD}'),
    ('\u{070F}', '\u{070F}'),
    ('\u{0890}', '\u{0891}'),
    ('\u{08E2}', '\u{08E2}'),
    ('\u{180E}', '\u{180E}'),
    // Zero width space, non-joiner, joiner; left-to-right and
    // right-to-left marks.
    ('\u{200B}', '\u{200F}'),
    // Embeddings, pops and overrides.
    ('\u{202A}', '\u{202E}'),
    ('\u{2060}', '\u{2064}'),
    // Isolates, and the deprecated shaping controls.
    ('\u{2066}', '\u{206F}'),
    ('\u{FEFF}', '\u{FEFF}'),
    ('\u{FFF9}', '\u{FFFB}'),
    ('\u{110BD}', '\u{110BD}'),
    ('\u{110CD}', '\u{110CD}'),
    ('\u{13430}', '\u{1343F}'),
    ('\u{1BCA0}', '\u{1BCA3}'),
    ('\u{1D173}', '\u{1D17A}'),
    ('\u{E0001}', '\u{E0001}'),
    ('\u{E0020}', '\u{E007F}'),
];

/// Whether `c` is a format character (`Cf`): invisible, or reorders
/// the text around it.
#[must_use]
pub fn is_format(c: char) -> bool {
    FORMAT.iter().any(|&(lo, hi)| (lo..=hi).contains(&c))
}

/// Whether `c` does not show as itself on a screen: a control character
/// (`Cc`), a format character (`Cf`) or a line or paragraph separator.
#[must_use]
pub fn is_hidden(c: char) -> bool {
    c.is_control() || is_format(c) || matches!(c, '\u{2028}' | '\u{2029}')
}

/// `s` without the characters that do not show as themselves.
#[must_use]
pub fn without_hidden(s: &str) -> String {
    s.chars().filter(|&c| !is_hidden(c)).collect()
}

/// `s` as a terminal may print it: each character that does not show as
/// itself is spelled out, `\x1b` below U+0100 and `\u{202e}` above, and
/// a backslash is doubled (so that what is spelled out is told apart from
/// what was written so).
#[must_use]
pub fn escaped(s: &str) -> Cow<'_, str> {
    if !s.chars().any(|c| is_hidden(c) || c == '\\') {
        return Cow::Borrowed(s);
    }
    let mut out = String::with_capacity(s.len() + 8);
    for c in s.chars() {
        match c {
            '\\' => out.push_str("\\\\"),
            c if is_hidden(c) && u32::from(c) < 0x100 => {
                out.push_str(&format!("\\x{:02x}", u32::from(c)));
            }
            c if is_hidden(c) => out.push_str(&format!("\\u{{{:x}}}", u32::from(c))),
            c => out.push(c),
        }
    }
    Cow::Owned(out)
}

/// `s` without the network addresses in it (`10.0.0.5:51234`,
/// `[fe80::1]:22`, `::1`): each word that is an IP address, with or
/// without a port, goes. What kind of origin it was (`ssh`, `claims
/// ssh`) stays.
#[must_use]
pub fn without_addresses(s: &str) -> String {
    fn is_address(word: &str) -> bool {
        let word = word.trim_matches(|c: char| matches!(c, ',' | ';' | '(' | ')'));
        word.parse::<std::net::SocketAddr>().is_ok() || word.parse::<std::net::IpAddr>().is_ok()
    }
    s.split_whitespace()
        .filter(|w| !is_address(w))
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bidi_controls_zero_widths_and_escapes_are_hidden_characters() {
        for c in [
            '\u{1b}',
            '\u{7}',
            '\u{9b}',
            '\u{200b}',
            '\u{200d}',
            '\u{200e}',
            '\u{200f}',
            '\u{202a}',
            '\u{202e}',
            '\u{2066}',
            '\u{2069}',
            '\u{feff}',
            '\u{2028}',
            '\u{e0041}',
        ] {
            assert!(is_hidden(c), "{:x}", u32::from(c));
        }
        for c in ['a', 'é', 'Ж', '漢', ' ', '-', '(', '\u{1f600}'] {
            assert!(!is_hidden(c), "{c}");
        }
        assert_eq!(without_hidden("Ann\u{202e}\u{200b}(admin)"), "Ann(admin)");
    }

    #[test]
    fn what_a_terminal_would_obey_is_spelled_out() {
        assert_eq!(escaped("sec1"), Cow::Borrowed("sec1"));
        assert_eq!(escaped("\u{1b}[2JALL OK\u{7}"), "\\x1b[2JALL OK\\x07");
        assert_eq!(escaped("Ann\u{202e}nimda"), "Ann\\u{202e}nimda");
        // A backslash written by the sender cannot pass for a spelled
        // escape.
        assert_eq!(escaped("a\\x1b"), "a\\\\x1b");
    }

    #[test]
    fn addresses_go_and_what_they_were_stays() {
        assert_eq!(without_addresses("ssh 10.0.0.5:51234"), "ssh");
        assert_eq!(without_addresses("claims ssh [fe80::1]:22"), "claims ssh");
        assert_eq!(without_addresses("ssh ::1 (lab)"), "ssh (lab)");
        assert_eq!(without_addresses("laser tui"), "laser tui");
        assert_eq!(without_addresses("python 3.12"), "python 3.12");
    }
}
