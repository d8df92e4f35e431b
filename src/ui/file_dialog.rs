//! Native file dialogs beside the typed paths (issue 12, "Loose ends"). A "Browse…" button
//! opens the desktop's file chooser through `rfd` — the XDG desktop portal over D-Bus, or
//! `zenity` when no portal answers — on a worker thread, so the window keeps drawing (and the
//! booth's previews keep moving) while the dialog is open; the chosen path replaces the field's
//! text, which stays editable. The next dialog opens in the folder of the last choice, or else
//! in the folder of the path already typed.
//!
//! A desktop with neither a portal nor `zenity` (a bare X server, as under Xvfb) shows no
//! dialog: rfd then answers as if the operator had cancelled, so the screen says that nothing
//! was chosen and that the path can be typed.

use std::path::{Path, PathBuf};

use crossbeam_channel::{Receiver, TryRecvError};

/// What a dialog chooses.
#[derive(Debug, Clone, Copy)]
pub enum Choice {
    /// An existing file, offered with these filters (name, extensions without the dot).
    File(&'static [(&'static str, &'static [&'static str])]),
    /// An existing folder (a recording).
    Folder,
    /// A file to write, offered with these filters and this default name; the dialog asks
    /// before replacing an existing file.
    Save {
        filters: &'static [(&'static str, &'static [&'static str])],
        file_name: &'static str,
    },
}

/// Said when a dialog returned nothing.
pub const NOTHING_CHOSEN: &str = "Nothing chosen (if no dialog opened, this desktop has no file \
                                  chooser portal or zenity: type the path).";

/// The dialogs of one screen: at most one open at a time, and the last folder chosen.
#[derive(Default)]
pub struct FileDialogs {
    last_folder: Option<PathBuf>,
    /// The field a dialog is open for, and where its answer arrives.
    open: Option<(String, Receiver<Option<PathBuf>>)>,
    note: Option<(String, String)>,
}

/// The folder a dialog starts in for a field holding `typed`: the field's own folder if it
/// exists (a folder itself, or a file's parent), else none (the chooser's default).
pub fn folder_of(typed: &str) -> Option<PathBuf> {
    let path = Path::new(typed.trim());
    if typed.trim().is_empty() {
        return None;
    }
    if path.is_dir() {
        return Some(path.to_path_buf());
    }
    path.parent()
        .filter(|p| !p.as_os_str().is_empty() && p.is_dir())
        .map(Path::to_path_buf)
}

impl FileDialogs {
    /// Where the next dialog for a field holding `typed` opens.
    pub fn start_folder(&self, typed: &str) -> Option<PathBuf> {
        self.last_folder.clone().or_else(|| folder_of(typed))
    }

    /// Records a choice: its folder is where the next dialog opens.
    fn chosen(&mut self, path: &Path) {
        self.last_folder = if path.is_dir() {
            path.parent()
                .map(Path::to_path_buf)
                .or(Some(path.to_path_buf()))
        } else {
            path.parent().map(Path::to_path_buf)
        };
    }

    /// Draws a "Browse…" button for the field `id` holding `text`; a choice that arrives for
    /// this field replaces `text`. Returns whether it did.
    pub fn browse_button(
        &mut self,
        ui: &mut egui::Ui,
        id: &str,
        title: &str,
        choice: Choice,
        text: &mut String,
    ) -> bool {
        let mut changed = false;
        if let Some((field, answer)) = &self.open {
            if field == id {
                match answer.try_recv() {
                    Ok(Some(path)) => {
                        *text = path.display().to_string();
                        self.chosen(&path);
                        self.open = None;
                        self.note = None;
                        changed = true;
                    }
                    Ok(None) | Err(TryRecvError::Disconnected) => {
                        self.open = None;
                        self.note = Some((id.to_string(), NOTHING_CHOSEN.to_string()));
                    }
                    Err(TryRecvError::Empty) => {
                        ui.ctx()
                            .request_repaint_after(std::time::Duration::from_millis(100));
                    }
                }
            }
        }
        let busy = self.open.is_some();
        let button = ui
            .add_enabled(!busy, egui::Button::new("Browse…"))
            .on_hover_text(title);
        if button.clicked() {
            let start = self.start_folder(text);
            let title = title.to_string();
            let (tx, rx) = crossbeam_channel::bounded(1);
            let spawned = std::thread::Builder::new()
                .name("file-dialog".into())
                .spawn(move || {
                    let mut dialog = rfd::FileDialog::new().set_title(title);
                    if let Some(folder) = start {
                        dialog = dialog.set_directory(folder);
                    }
                    let picked = match choice {
                        Choice::File(filters) => {
                            for (name, extensions) in filters {
                                dialog = dialog.add_filter(*name, extensions);
                            }
                            dialog.pick_file()
                        }
                        Choice::Folder => dialog.pick_folder(),
                        Choice::Save { filters, file_name } => {
                            for (name, extensions) in filters {
                                dialog = dialog.add_filter(*name, extensions);
                            }
                            dialog.set_file_name(file_name).save_file()
                        }
                    };
                    let _ = tx.send(picked);
                });
            match spawned {
                Ok(_) => {
                    self.open = Some((id.to_string(), rx));
                    self.note = None;
                }
                Err(e) => {
                    self.note = Some((id.to_string(), format!("Cannot open a file dialog: {e}")))
                }
            }
        }
        if let Some((field, note)) = &self.note {
            if field == id {
                ui.weak(note);
            }
        }
        changed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dialogs_start_in_the_last_folder_chosen_else_in_the_typed_one() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("model.dat");
        std::fs::write(&file, b"x").unwrap();
        let sub = dir.path().join("recording");
        std::fs::create_dir(&sub).unwrap();
        let mut dialogs = FileDialogs::default();
        // Nothing chosen yet: the typed path's folder, a folder itself, or nothing.
        assert_eq!(
            dialogs.start_folder(&file.display().to_string()),
            Some(dir.path().to_path_buf())
        );
        assert_eq!(
            dialogs.start_folder(&sub.display().to_string()),
            Some(sub.clone())
        );
        assert_eq!(dialogs.start_folder("demo"), None);
        assert_eq!(dialogs.start_folder(""), None);
        assert_eq!(dialogs.start_folder("/no/such/dir/file.dat"), None);
        // A chosen recording folder: the next dialog opens beside it, for every field.
        dialogs.chosen(&sub);
        assert_eq!(dialogs.start_folder(""), Some(dir.path().to_path_buf()));
        dialogs.chosen(&file);
        assert_eq!(dialogs.start_folder("demo"), Some(dir.path().to_path_buf()));
    }
}
