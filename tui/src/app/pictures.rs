//! `P`: the step and the Bode plot of the edited axis written to SVG
//! files, the live gains and the edited ones (when there are) drawn over
//! each other, with the twin's delay; the note says where they went.

use std::path::{Path, PathBuf};

use twin_node::plot::{kinds, overlay, svg};

use super::App;
use crate::editor::Note;

/// The folder of the first of `files`.
fn dir_of(files: &[PathBuf]) -> String {
    files
        .first()
        .and_then(|f| f.parent())
        .map_or_else(|| ".".to_owned(), |d| d.display().to_string())
}

/// The pictures' size, px.
const SIZE: (u32, u32) = (900, 600);

impl App {
    /// Writes the pictures into the dashboard's folder, and says where.
    pub fn save_pictures(&mut self) {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let dir = self.pictures_dir.clone();
        let stamp = twin::utc::stamp(secs);
        let note = match self.write_pictures(&dir, &stamp) {
            Ok(files) => Note::Info(format!(
                "pictures in {}: laser-{}-{}-{{step,bode}}-{stamp}.svg",
                dir_of(&files),
                self.unit,
                self.editor.axis
            )),
            Err(e) => Note::Refused(format!("pictures: {e:#}")),
        };
        self.editor.note = Some(note);
        self.dirty = true;
    }

    /// The step and Bode files of the edited axis in `dir`, named with
    /// the unit, the axis and `stamp`.
    pub(crate) fn write_pictures(&self, dir: &Path, stamp: &str) -> anyhow::Result<Vec<PathBuf>> {
        let axis = self.editor.axis;
        let config = self.config();
        let live = self.live_gains(axis);
        let mut sets = vec![("live".to_owned(), live)];
        if let Some(edited) = self.editor.pending(axis, live) {
            sets.push(("edited".to_owned(), edited));
        }
        let delay_ms = self.delay_ms();
        let mut steps = Vec::new();
        let mut bodes = Vec::new();
        for (name, gains) in &sets {
            let (step, _) = kinds::step(&config, axis, gains, None, 0.6, None)?;
            steps.push((name.clone(), step));
            bodes.push((name.clone(), kinds::bode(&config, axis, gains, delay_ms)?));
        }
        let dir =
            std::fs::canonicalize(dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
        let mut files = Vec::new();
        for (kind, figures) in [("step", steps), ("bode", bodes)] {
            let file = dir.join(format!("laser-{}-{axis}-{kind}-{stamp}.svg", self.unit));
            let text = svg(&overlay(figures), SIZE.0, SIZE.1)?;
            std::fs::write(&file, text)
                .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", file.display()))?;
            files.push(file);
        }
        Ok(files)
    }
}
