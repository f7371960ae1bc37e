//! Motion-JPEG in AVI, what webcam tools record (`ffmpeg -f v4l2 -input_format
//! mjpeg -i /dev/video0 -c copy run.avi`, guvcview, VLC): a RIFF file
//! whose `movi` list holds one JPEG a frame in `##dc` (or `##db`) chunks,
//! the frame period in the `avih` header. Only the index is read here
//! (where each frame's bytes are); the frames are read one by one.
//! OpenDML files over 1 GB continue in `AVIX` RIFF chunks, which are read
//! too. A file cut short keeps the frames before the cut.

use std::io::{Read, Seek, SeekFrom};

use thiserror::Error;

/// Why a file gives no frames.
#[derive(Debug, Error)]
pub enum AviError {
    /// Not a RIFF AVI file.
    #[error("not an AVI file (no RIFF AVI header)")]
    NotAvi,
    /// No frame in it.
    #[error("an AVI file without video frames")]
    NoFrames,
    /// It could not be read.
    #[error("cannot read the AVI file: {0}")]
    Io(#[from] std::io::Error),
}

/// Where an AVI file's frames are.
#[derive(Debug, Clone, PartialEq)]
pub struct AviIndex {
    /// Each frame's offset and length in the file, bytes.
    pub frames: Vec<(u64, u32)>,
    /// The frame period the header gives, us (0 when it gives none).
    pub us_per_frame: u32,
    /// Whether the file ends inside a chunk (cut short).
    pub cut: bool,
}

/// The most chunks read (a bound on a damaged file's cost).
const MAX_CHUNKS: usize = 10_000_000;

/// Reads the index of the AVI file in `r`.
pub fn index<R: Read + Seek>(r: &mut R) -> Result<AviIndex, AviError> {
    let len = r.seek(SeekFrom::End(0))?;
    r.seek(SeekFrom::Start(0))?;
    let mut head = [0u8; 12];
    if r.read_exact(&mut head).is_err() || &head[0..4] != b"RIFF" || &head[8..12] != b"AVI " {
        return Err(AviError::NotAvi);
    }
    let mut out = AviIndex {
        frames: Vec::new(),
        us_per_frame: 0,
        cut: false,
    };
    // Walk every chunk, descending into LISTs (hdrl, movi, rec) and the
    // RIFF AVIX extensions.
    let mut at = 12u64;
    let mut chunks = 0;
    while at + 8 <= len && chunks < MAX_CHUNKS {
        chunks += 1;
        r.seek(SeekFrom::Start(at))?;
        let mut h = [0u8; 8];
        r.read_exact(&mut h)?;
        let id = [h[0], h[1], h[2], h[3]];
        let size = u32::from_le_bytes([h[4], h[5], h[6], h[7]]);
        let body = at + 8;
        if &id == b"LIST" || &id == b"RIFF" {
            // The list's type, then its chunks.
            at = body + 4;
            continue;
        }
        if body + u64::from(size) > len {
            out.cut = true;
            break;
        }
        if &id == b"avih" && size >= 4 {
            let mut v = [0u8; 4];
            r.read_exact(&mut v)?;
            out.us_per_frame = u32::from_le_bytes(v);
        } else if id[0].is_ascii_digit()
            && id[1].is_ascii_digit()
            && (&id[2..4] == b"dc" || &id[2..4] == b"db")
            && size > 0
        {
            out.frames.push((body, size));
        }
        // Chunks are padded to an even length.
        at = body + u64::from(size) + u64::from(size & 1);
    }
    if out.frames.is_empty() {
        return Err(AviError::NoFrames);
    }
    Ok(out)
}

/// An AVI file of `jpegs` (each a JPEG frame of `width x height`) at one
/// frame every `us_per_frame`: the smallest file [`index`] and common
/// players read (a header list with `avih` and a video stream, the
/// `movi` list, an `idx1` index).
#[must_use]
pub fn write_mjpeg(jpegs: &[Vec<u8>], width: u32, height: u32, us_per_frame: u32) -> Vec<u8> {
    fn chunk(out: &mut Vec<u8>, id: &[u8; 4], body: &[u8]) {
        out.extend_from_slice(id);
        out.extend_from_slice(&(body.len() as u32).to_le_bytes());
        out.extend_from_slice(body);
        if body.len() % 2 == 1 {
            out.push(0);
        }
    }
    fn list(kind: &[u8; 4], body: &[u8]) -> Vec<u8> {
        let mut out = Vec::with_capacity(body.len() + 12);
        out.extend_from_slice(b"LIST");
        out.extend_from_slice(&(body.len() as u32 + 4).to_le_bytes());
        out.extend_from_slice(kind);
        out.extend_from_slice(body);
        out
    }
    let n = jpegs.len() as u32;
    let largest = jpegs.iter().map(Vec::len).max().unwrap_or(0) as u32;
    let le = |v: u32| v.to_le_bytes();
    let mut avih = Vec::new();
    for v in [
        us_per_frame,
        0,
        0,
        0x10,
        n,
        0,
        1,
        largest,
        width,
        height,
        0,
        0,
        0,
        0,
    ] {
        avih.extend_from_slice(&le(v));
    }
    let mut strh = Vec::new();
    strh.extend_from_slice(b"vidsMJPG");
    for v in [0, 0, 0, us_per_frame, 1_000_000, 0, n, largest, u32::MAX, 0] {
        strh.extend_from_slice(&le(v));
    }
    strh.extend_from_slice(&[0; 8]);
    let mut strf = Vec::new();
    strf.extend_from_slice(&le(40));
    strf.extend_from_slice(&le(width));
    strf.extend_from_slice(&le(height));
    strf.extend_from_slice(&1u16.to_le_bytes());
    strf.extend_from_slice(&24u16.to_le_bytes());
    strf.extend_from_slice(b"MJPG");
    strf.extend_from_slice(&le(width * height * 3));
    strf.extend_from_slice(&[0; 16]);
    let mut strl = Vec::new();
    chunk(&mut strl, b"strh", &strh);
    chunk(&mut strl, b"strf", &strf);
    let mut hdrl = Vec::new();
    chunk(&mut hdrl, b"avih", &avih);
    hdrl.extend(list(b"strl", &strl));
    let mut movi = Vec::new();
    let mut idx1 = Vec::new();
    for j in jpegs {
        let offset = movi.len() as u32 + 4;
        chunk(&mut movi, b"00dc", j);
        idx1.extend_from_slice(b"00dc");
        idx1.extend_from_slice(&le(0x10));
        idx1.extend_from_slice(&le(offset));
        idx1.extend_from_slice(&le(j.len() as u32));
    }
    let mut body = Vec::new();
    body.extend_from_slice(b"AVI ");
    body.extend(list(b"hdrl", &hdrl));
    body.extend(list(b"movi", &movi));
    chunk(&mut body, b"idx1", &idx1);
    let mut out = Vec::with_capacity(body.len() + 8);
    out.extend_from_slice(b"RIFF");
    out.extend_from_slice(&(body.len() as u32).to_le_bytes());
    out.extend(body);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    #[test]
    fn the_frames_of_a_written_file_are_found_in_order_with_its_rate() {
        let frames = vec![
            vec![0xFF, 0xD8, 1, 2, 3],
            vec![0xFF, 0xD8, 4],
            vec![0xFF, 0xD8],
        ];
        let file = write_mjpeg(&frames, 640, 480, 33_333);
        let idx = index(&mut Cursor::new(&file)).expect("index");
        assert_eq!(idx.us_per_frame, 33_333);
        assert!(!idx.cut);
        let got: Vec<&[u8]> = idx
            .frames
            .iter()
            .map(|&(o, n)| &file[o as usize..o as usize + n as usize])
            .collect();
        assert_eq!(got, frames.iter().map(Vec::as_slice).collect::<Vec<_>>());
    }

    #[test]
    fn a_cut_file_keeps_its_whole_frames_and_other_files_are_refused() {
        let frames = vec![vec![7u8; 100], vec![8u8; 100], vec![9u8; 100]];
        let file = write_mjpeg(&frames, 8, 8, 40_000);
        let idx = index(&mut Cursor::new(&file)).expect("index");
        let cut_at = idx.frames[2].0 as usize + 50;
        let cut = index(&mut Cursor::new(&file[..cut_at])).expect("the first two");
        assert_eq!(cut.frames.len(), 2);
        assert!(cut.cut);
        assert!(matches!(
            index(&mut Cursor::new(b"RIFF\x04\x00\x00\x00WAVE")),
            Err(AviError::NotAvi)
        ));
        assert!(matches!(
            index(&mut Cursor::new(write_mjpeg(&[], 8, 8, 1))),
            Err(AviError::NoFrames)
        ));
    }
}
