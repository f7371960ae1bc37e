//! The fuzz targets on stable Rust, without libFuzzer: every corpus file
//! of every target through its function, then a fixed set of mutations
//! of them (byte flips, inserts, deletions, truncations, splices). A panic
//! or a broken property in a target fails the test, and names the input.

#[path = "fuzz/targets.rs"]
mod targets;

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::PathBuf;

use twin::rng::Rng;

/// Mutations of one target's corpus, and the longest corpus file they
/// start from: a few thousand, about a second in a debug build. Parameter
/// files that choose a sampled profile take a second each to analyse
/// there, so the long ones run whole but are not mutated.
fn plan(target: &str) -> (usize, usize) {
    match target {
        "twin_request" => (3000, 1024),
        _ => (3000, MAX_LEN),
    }
}

/// Largest mutated input, bytes (libFuzzer's default `-max_len` is of
/// the same order).
const MAX_LEN: usize = 64 * 1024;

fn corpus(target: &str) -> Vec<(PathBuf, Vec<u8>)> {
    let dir = crate::support::repo_root()
        .join("tests/fuzz/corpus")
        .join(target);
    let mut files: Vec<(PathBuf, Vec<u8>)> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|entry| {
            let path = entry.expect("a corpus entry").path();
            let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            (path, bytes)
        })
        .collect();
    // The same order on every machine: the mutations depend on it.
    files.sort();
    files
}

/// Bytes that matter to the decoders: JSON and CSV punctuation, digits,
/// signs, exponents, line ends, and bytes that are not UTF-8.
const INTERESTING: &[u8] = b"{}[]\":,.-+eE0123456789\n\r \t\0\xff\x80";

/// One to four random edits of `input`, or a splice with `other`.
fn mutate(rng: &mut Rng, input: &[u8], other: &[u8]) -> Vec<u8> {
    let mut out = input.to_vec();
    for _ in 0..=rng.below(4) {
        let len = out.len();
        match rng.below(8) {
            0 if len > 0 => {
                let i = rng.below(len);
                out[i] ^= 1 << rng.below(8);
            }
            1 if len > 0 => {
                let i = rng.below(len);
                out[i] = rng.next_u64() as u8;
            }
            2 => {
                let b = INTERESTING[rng.below(INTERESTING.len())];
                out.insert(rng.below(len + 1), b);
            }
            3 if len > 0 => {
                let i = rng.below(len);
                let n = 1 + rng.below((len - i).min(16));
                out.drain(i..i + n);
            }
            4 => out.truncate(rng.below(len + 1)),
            5 if len > 0 => {
                // An f64 or an integer overwritten: lengths, times, counts.
                let i = rng.below(len);
                let v = match rng.below(4) {
                    0 => u64::MAX,
                    1 => f64::NAN.to_bits(),
                    2 => f64::INFINITY.to_bits(),
                    _ => rng.next_u64(),
                };
                for (k, b) in v.to_le_bytes().into_iter().enumerate() {
                    if let Some(x) = out.get_mut(i + k) {
                        *x = b;
                    }
                }
            }
            6 if len > 0 => {
                // A piece repeated: a second field, a second row.
                let i = rng.below(len);
                let n = 1 + rng.below((len - i).min(64));
                let piece = out[i..i + n].to_vec();
                let at = rng.below(len + 1);
                out.splice(at..at, piece);
            }
            _ if !other.is_empty() => {
                // The head of one input and the tail of another.
                let cut = rng.below(len + 1);
                let from = rng.below(other.len());
                out.truncate(cut);
                out.extend_from_slice(&other[from..]);
            }
            _ => {}
        }
    }
    out.truncate(MAX_LEN);
    out
}

/// Runs `f` on `input`; a panic fails the test with the input shown.
fn check(target: &str, f: fn(&[u8]), what: &str, input: &[u8]) {
    if catch_unwind(AssertUnwindSafe(|| f(input))).is_err() {
        let shown = String::from_utf8_lossy(&input[..input.len().min(512)]);
        panic!(
            "fuzz target {target} failed on {what} ({} bytes): {shown:?}\n\
             (save these bytes to tests/fuzz/corpus/{target}/ and rerun)",
            input.len()
        );
    }
}

#[test]
fn every_fuzz_corpus_input_and_its_mutations_keep_the_targets_properties() {
    for (target, f) in targets::TARGETS {
        let files = corpus(target);
        assert!(
            files.len() >= 3,
            "{target}: a corpus of {} files",
            files.len()
        );
        for (path, bytes) in &files {
            check(target, f, &path.display().to_string(), bytes);
        }
        let (mutations, longest) = plan(target);
        let seeds: Vec<&(PathBuf, Vec<u8>)> =
            files.iter().filter(|(_, b)| b.len() <= longest).collect();
        let mut rng = Rng::new(0x1A5E_2026_F022_u64 ^ target.len() as u64);
        for k in 0..mutations {
            let (path, input) = seeds[rng.below(seeds.len())];
            let (_, other) = seeds[rng.below(seeds.len())];
            let mutated = mutate(&mut rng, input, other);
            let what = format!("mutation {k} of {}", path.display());
            check(target, f, &what, &mutated);
        }
    }
}

#[test]
fn a_broken_property_fails_the_corpus_check() {
    fn broken(data: &[u8]) {
        assert!(data.len() < 4, "a property that does not hold");
    }
    let outcome = catch_unwind(|| check("broken", broken, "a test input", b"12345"));
    assert!(outcome.is_err(), "a failing target went unnoticed");
}
