//! Where frames come from, as `--source` names it, and the capture times
//! of a folder of frames (`timestamps.csv`). Parsing only: the node opens
//! them.

use std::path::PathBuf;
use std::str::FromStr;

/// A source of frames.
#[derive(Debug, Clone, PartialEq)]
pub enum SourceSpec {
    /// `file:DIR`: the PNG and JPEG frames of a folder, in name order; or
    /// `file:VIDEO.avi`: the frames of a Motion-JPEG AVI file.
    Dir(PathBuf),
    /// `render`: the virtual webcam, drawing the dot where the bus (or,
    /// offline, a path of its own) puts it.
    Render,
    /// `v4l:/dev/videoN[:WxH][@FPS][:mjpeg|yuyv]`: a V4L2 webcam.
    V4l {
        /// The device.
        device: PathBuf,
        /// The frame size asked for, px.
        size: Option<(u32, u32)>,
        /// The frame rate asked for, Hz.
        fps: Option<f64>,
        /// The pixel format asked for.
        format: Option<V4lFormat>,
    },
}

/// A webcam's pixel format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum V4lFormat {
    /// Motion JPEG.
    Mjpeg,
    /// YUV 4:2:2.
    Yuyv,
}

impl FromStr for SourceSpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let expected = "expected file:DIR, render or v4l:/dev/videoN[:WxH][@FPS][:mjpeg|yuyv]";
        match s.split_once(':') {
            None if s == "render" => Ok(SourceSpec::Render),
            Some(("file", path)) if !path.is_empty() => Ok(SourceSpec::Dir(PathBuf::from(path))),
            Some(("v4l", rest)) if !rest.is_empty() => parse_v4l(rest),
            _ => Err(format!("--source {s}: {expected}")),
        }
    }
}

fn parse_v4l(rest: &str) -> Result<SourceSpec, String> {
    let mut parts = rest.split(':');
    let device = PathBuf::from(parts.next().unwrap_or_default());
    let (mut size, mut fps, mut format) = (None, None, None);
    for part in parts {
        let (dims, rate) = match part.split_once('@') {
            Some((d, r)) => (d, Some(r)),
            None => (part, None),
        };
        match dims {
            "mjpeg" => format = Some(V4lFormat::Mjpeg),
            "yuyv" => format = Some(V4lFormat::Yuyv),
            "" => {}
            d => {
                let (w, h) = d
                    .split_once('x')
                    .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
                    .filter(|&(w, h): &(u32, u32)| w > 0 && h > 0)
                    .ok_or_else(|| format!("v4l: {d:?} is no WIDTHxHEIGHT nor mjpeg or yuyv"))?;
                size = Some((w, h));
            }
        }
        if let Some(r) = rate {
            let hz: f64 = r
                .parse()
                .ok()
                .filter(|v: &f64| v.is_finite() && *v > 0.0 && *v <= 1000.0)
                .ok_or_else(|| format!("v4l: @{r} is no frame rate from 0 to 1000 Hz"))?;
            fps = Some(hz);
        }
    }
    Ok(SourceSpec::V4l {
        device,
        size,
        fps,
        format,
    })
}

/// The capture times of a folder's frames from its `timestamps.csv`
/// (`frame,t_s`, a header row, one row a frame in name order from 0):
/// `Ok(times)` one a frame, or why the file cannot be used.
pub fn timestamps(text: &str, frames: usize) -> Result<Vec<f64>, String> {
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    match lines.next().map(|h| h.replace(' ', "")) {
        Some(h) if h == "frame,t_s" => {}
        Some(h) => return Err(format!("its header is {h:?}, not \"frame,t_s\"")),
        None => return Err("it is empty".into()),
    }
    let mut times = vec![f64::NAN; frames];
    for (n, line) in lines.enumerate() {
        let row = n + 2;
        let (f, t) = line
            .split_once(',')
            .ok_or_else(|| format!("row {row}: {line:?} is not frame,t_s"))?;
        let f: usize = f
            .trim()
            .parse()
            .map_err(|_| format!("row {row}: frame {:?} is no frame number", f.trim()))?;
        let t: f64 = t
            .trim()
            .parse()
            .ok()
            .filter(|t: &f64| t.is_finite())
            .ok_or_else(|| format!("row {row}: t_s {:?} is no finite time", t.trim()))?;
        let slot = times
            .get_mut(f)
            .ok_or_else(|| format!("row {row}: frame {f}, but the folder has {frames} frames"))?;
        if !slot.is_nan() {
            return Err(format!("row {row}: frame {f} twice"));
        }
        *slot = t;
    }
    if let Some(missing) = times.iter().position(|t| t.is_nan()) {
        return Err(format!("frame {missing} has no time ({frames} frames)"));
    }
    if let Some(i) = times.windows(2).position(|w| w[1] <= w[0]) {
        return Err(format!(
            "the times go back at frame {}: {} s after {} s",
            i + 1,
            times[i + 1],
            times[i]
        ));
    }
    Ok(times)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sources_are_parsed_or_refused_with_the_forms_expected() {
        assert_eq!("render".parse(), Ok(SourceSpec::Render));
        assert_eq!(
            "file:frames".parse(),
            Ok(SourceSpec::Dir(PathBuf::from("frames")))
        );
        assert_eq!(
            "v4l:/dev/video0:640x480@30:mjpeg".parse(),
            Ok(SourceSpec::V4l {
                device: PathBuf::from("/dev/video0"),
                size: Some((640, 480)),
                fps: Some(30.0),
                format: Some(V4lFormat::Mjpeg),
            })
        );
        let e = "webcam".parse::<SourceSpec>().expect_err("unknown");
        assert!(e.starts_with("--source webcam: expected file:DIR"), "{e}");
        let e = "v4l:/dev/video0:640by480"
            .parse::<SourceSpec>()
            .expect_err("size");
        assert!(e.contains("no WIDTHxHEIGHT"), "{e}");
        let e = "v4l:/dev/video0:640x480@0"
            .parse::<SourceSpec>()
            .expect_err("fps");
        assert!(e.contains("no frame rate"), "{e}");
    }

    #[test]
    fn timestamps_give_one_time_a_frame_or_say_what_is_wrong() {
        let ok = "frame,t_s\n0,0.5\n1,0.533\n2,0.567\n";
        assert_eq!(timestamps(ok, 3), Ok(vec![0.5, 0.533, 0.567]));
        for (text, frames, said) in [
            ("", 1, "it is empty"),
            ("frame,time\n0,1\n", 1, "its header is \"frame,time\""),
            ("frame,t_s\n0,0.5\n", 2, "frame 1 has no time (2 frames)"),
            (
                "frame,t_s\n0,0.5\n5,0.6\n",
                2,
                "row 3: frame 5, but the folder has 2",
            ),
            (
                "frame,t_s\n0,0.5\n1,0.4\n",
                2,
                "the times go back at frame 1",
            ),
            ("frame,t_s\n0,0.5\n0,0.6\n", 2, "row 3: frame 0 twice"),
            (
                "frame,t_s\n0,NaN\n",
                1,
                "row 2: t_s \"NaN\" is no finite time",
            ),
        ] {
            let e = timestamps(text, frames).expect_err(text);
            assert!(e.starts_with(said), "{text:?}: {e}");
        }
    }
}
