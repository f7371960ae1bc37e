//! Keys from the raw bytes of an SSH channel, as the same crossterm key
//! events the local dashboard reads: several keys in one packet, a
//! sequence cut between two packets, a lone Esc.

use crossterm::event::Event;

/// Longest escape sequence kept while waiting for its end; longer ones
/// are dropped (a client sending garbage cannot grow it).
const MAX_PENDING: usize = 64;

const ESC: u8 = 0x1b;

/// Turns a channel's bytes into key events.
#[derive(Debug, Default)]
pub struct Decoder {
    pending: Vec<u8>,
}

impl Decoder {
    /// The events in `bytes`, after what an earlier packet left
    /// unfinished. An Esc that ends a packet is the Esc key (a terminal
    /// sends a sequence in one write); bytes that make no event are
    /// dropped.
    pub fn feed(&mut self, bytes: &[u8]) -> Vec<Event> {
        let mut out = Vec::new();
        for (i, &b) in bytes.iter().enumerate() {
            let more = i + 1 < bytes.len();
            // A new Esc while one waits: the waiting one was a key.
            if b == ESC && self.pending == [ESC] {
                self.emit(&mut out);
            }
            self.pending.push(b);
            if self.pending == [ESC] && more {
                continue;
            }
            match terminput::Event::parse_from(&self.pending) {
                Ok(Some(event)) => {
                    if let Ok(e) = terminput_crossterm::to_crossterm(event) {
                        out.push(e);
                    }
                    self.pending.clear();
                }
                // Unfinished: wait for the rest.
                Ok(None) if self.pending.len() < MAX_PENDING => {}
                Ok(None) | Err(_) => self.pending.clear(),
            }
        }
        out
    }

    fn emit(&mut self, out: &mut Vec<Event>) {
        if let Ok(Some(e)) = terminput::Event::parse_from(&self.pending)
            && let Ok(e) = terminput_crossterm::to_crossterm(e)
        {
            out.push(e);
        }
        self.pending.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

    fn codes(events: &[Event]) -> Vec<(KeyCode, KeyModifiers)> {
        events
            .iter()
            .filter_map(|e| match e {
                Event::Key(KeyEvent {
                    code, modifiers, ..
                }) => Some((*code, *modifiers)),
                _ => None,
            })
            .collect()
    }

    const NONE: KeyModifiers = KeyModifiers::NONE;

    #[test]
    fn several_keys_in_one_packet_are_each_a_key() {
        let mut d = Decoder::default();
        let got = codes(&d.feed(b"\x1b[A\x1b[Bxy\r\x7f"));
        assert_eq!(
            got,
            [
                (KeyCode::Up, NONE),
                (KeyCode::Down, NONE),
                (KeyCode::Char('x'), NONE),
                (KeyCode::Char('y'), NONE),
                (KeyCode::Enter, NONE),
                (KeyCode::Backspace, NONE),
            ]
        );
    }

    #[test]
    fn a_lone_esc_is_esc_and_a_cut_sequence_waits_for_its_end() {
        let mut d = Decoder::default();
        assert_eq!(codes(&d.feed(b"\x1b")), [(KeyCode::Esc, NONE)]);
        assert!(d.feed(b"\x1b[").is_empty());
        assert_eq!(codes(&d.feed(b"5~")), [(KeyCode::PageUp, NONE)]);
        // Two Escs in one packet are two keys.
        assert_eq!(
            codes(&d.feed(b"\x1b\x1b")),
            [(KeyCode::Esc, NONE), (KeyCode::Esc, NONE)]
        );
        // Ctrl-C, and the keys the dashboard uses.
        assert_eq!(
            codes(&d.feed(b"\x03q?")),
            [
                (KeyCode::Char('c'), KeyModifiers::CONTROL),
                (KeyCode::Char('q'), NONE),
                (KeyCode::Char('?'), NONE)
            ]
        );
        assert_eq!(codes(&d.feed(b"\t")), [(KeyCode::Tab, NONE)]);
    }

    #[test]
    fn garbage_is_dropped_and_never_grows_without_bound() {
        let mut d = Decoder::default();
        let mut junk = vec![0x1b, b'['];
        junk.extend(std::iter::repeat_n(b'1', 10_000));
        let _ = d.feed(&junk);
        assert!(d.pending.len() < MAX_PENDING);
        // Then keys again.
        assert_eq!(
            codes(&d.feed(b"\x1b[Cq")).last(),
            Some(&(KeyCode::Char('q'), NONE))
        );
        // Invalid UTF-8.
        let _ = d.feed(&[0xff, 0xfe, b'a']);
    }
}
