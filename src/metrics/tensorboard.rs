//! TensorBoard event files, written synchronously.
//!
//! tensorboard-rs 0.5.9's `SummaryWriter` hands every event to a background
//! thread: its `flush()` returns before anything is on disk (a process that
//! exits right after it lost every scalar here, 3 runs of 3), and two
//! writers started in the same second on one folder pick the same file name,
//! the second truncating the first. So we use its lower-level pieces (the
//! `RecordWriter` framing and the `summary::scalar` builder) on a file we
//! open ourselves: a name no other writer has (`create_new`), every event
//! written in the calling thread, and `flush` that returns once the bytes
//! are in the file. Text (the hyperparameters) is written as the text
//! plugin's string tensor, which `add_text` would do if it were implemented.

use std::fs::{File, OpenOptions};
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use protobuf::{Message, RepeatedField};
use tensorboard_proto::event::Event;
use tensorboard_proto::summary::{Summary, Summary_Value, SummaryMetadata, SummaryMetadata_PluginData};
use tensorboard_proto::tensor::TensorProto;
use tensorboard_proto::tensor_shape::{TensorShapeProto, TensorShapeProto_Dim};
use tensorboard_proto::types::DataType;
use tensorboard_rs::record_writer::RecordWriter;

use crate::error::{Error, Result};

/// One event file in a run folder. Events are framed into `pending` and
/// written whole by [`EventWriter::flush`]; a write that fails (a full
/// disk) is cut back to the last whole record, and a file that never got
/// one is removed, so TensorBoard never reads a torn record.
pub struct EventWriter {
    path: PathBuf,
    file: File,
    pending: Vec<u8>,
    /// Bytes of whole records in the file.
    committed: u64,
}

/// Pending bytes past which an event is written through at once.
const PENDING_LIMIT: usize = 64 * 1024;

fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

impl EventWriter {
    /// Creates a new event file in `dir`, never reusing an existing name.
    pub fn create(dir: &Path) -> Result<Self> {
        let host = std::env::var("HOSTNAME")
            .ok()
            .or_else(|| std::fs::read_to_string("/etc/hostname").ok())
            .map(|h| h.trim().replace(['/', '\\'], "_"))
            .filter(|h| !h.is_empty())
            .unwrap_or_else(|| "localhost".into());
        let secs = now() as u64;
        let pid = std::process::id();
        let mut n = 0;
        let (path, file) = loop {
            let path = dir.join(format!("events.out.tfevents.{secs:010}.{host}.{pid}.{n}"));
            match OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(file) => break (path, file),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && n < 1000 => n += 1,
                Err(e) => return Err(Error::io(path, e)),
            }
        };
        let mut writer = Self {
            path,
            file,
            pending: Vec::new(),
            committed: 0,
        };
        let mut version = Event::new();
        version.set_wall_time(now());
        version.set_file_version("brain.Event:2".to_string());
        writer.write_event(&version)?;
        writer.flush()?;
        Ok(writer)
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A scalar at `step` (x-axis: environment steps).
    pub fn scalar(&mut self, tag: &str, value: f64, step: u64) -> Result<()> {
        let summary = tensorboard_rs::summary::scalar(tag, value as f32);
        self.summary(summary, step)
    }

    /// Markdown text at `step`, shown in TensorBoard's Text tab.
    pub fn text(&mut self, tag: &str, markdown: &str, step: u64) -> Result<()> {
        let mut dim = TensorShapeProto_Dim::new();
        dim.set_size(1);
        let mut shape = TensorShapeProto::new();
        shape.set_dim(RepeatedField::from_vec(vec![dim]));
        let mut tensor = TensorProto::new();
        tensor.set_dtype(DataType::DT_STRING);
        tensor.set_tensor_shape(shape);
        tensor.set_string_val(RepeatedField::from_vec(vec![markdown.as_bytes().to_vec()]));

        let mut plugin = SummaryMetadata_PluginData::new();
        plugin.set_plugin_name("text".to_string());
        let mut metadata = SummaryMetadata::new();
        metadata.set_plugin_data(plugin);

        let mut value = Summary_Value::new();
        value.set_tag(tag.to_string());
        value.set_metadata(metadata);
        value.set_tensor(tensor);
        let mut summary = Summary::new();
        summary.set_value(RepeatedField::from_vec(vec![value]));
        self.summary(summary, step)
    }

    fn summary(&mut self, summary: Summary, step: u64) -> Result<()> {
        let mut event = Event::new();
        event.set_wall_time(now());
        event.set_step(step as i64);
        event.set_summary(summary);
        self.write_event(&event)
    }

    fn write_event(&mut self, event: &Event) -> Result<()> {
        let bytes = event
            .write_to_bytes()
            .map_err(|e| Error::Input(format!("{}: cannot encode an event: {e}", self.path.display())))?;
        RecordWriter::new(&mut self.pending)
            .write(&bytes)
            .map_err(|e| Error::io(&self.path, e))?;
        if self.pending.len() > PENDING_LIMIT {
            self.flush()?;
        }
        Ok(())
    }

    /// Puts everything written so far into the file before returning.
    pub fn flush(&mut self) -> Result<()> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let written = self
            .file
            .write_all(&self.pending)
            .and_then(|()| self.file.flush());
        match written {
            Ok(()) => {
                self.committed += self.pending.len() as u64;
                self.pending.clear();
                Ok(())
            }
            Err(e) => {
                // Nothing half-written stays: back to the last whole record.
                self.pending.clear();
                if self.committed == 0 {
                    let _ = std::fs::remove_file(&self.path);
                } else {
                    let _ = self.file.set_len(self.committed);
                    let _ = self.file.seek(SeekFrom::Start(self.committed));
                }
                Err(Error::io(&self.path, e))
            }
        }
    }
}

impl Drop for EventWriter {
    fn drop(&mut self) {
        let _ = self.flush();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reads back the records (length, crc, payload, crc) and parses each event.
    fn read_events(path: &Path) -> Vec<Event> {
        let bytes = std::fs::read(path).unwrap_or_default();
        let mut events = Vec::new();
        let mut at = 0;
        while at + 12 <= bytes.len() {
            let mut len = [0u8; 8];
            len.copy_from_slice(&bytes[at..at + 8]);
            let len = u64::from_le_bytes(len) as usize;
            let payload = &bytes[at + 12..at + 12 + len];
            events.push(Event::parse_from_bytes(payload).unwrap_or_default());
            at += 12 + len + 4;
        }
        events
    }

    #[test]
    fn writes_scalars_and_text_that_read_back_and_never_share_a_file() {
        let dir = std::env::temp_dir().join(format!("trainer-tb-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok();
        let mut a = EventWriter::create(&dir).expect("writer");
        let b = EventWriter::create(&dir).expect("second writer");
        assert_ne!(a.path(), b.path());
        a.scalar("charts/episodic_return", 21.0, 30).ok();
        a.text("hyperparameters", "|a|b|", 0).ok();
        a.flush().ok();
        let events = read_events(a.path());
        assert_eq!(events.len(), 3);
        assert_eq!(events[0].get_file_version(), "brain.Event:2");
        let v = &events[1].get_summary().get_value()[0];
        assert_eq!(
            (v.get_tag(), v.get_simple_value(), events[1].get_step()),
            ("charts/episodic_return", 21.0, 30)
        );
        let t = &events[2].get_summary().get_value()[0];
        assert_eq!(t.get_metadata().get_plugin_data().get_plugin_name(), "text");
        assert_eq!(t.get_tensor().get_string_val()[0], b"|a|b|".to_vec());
        std::fs::remove_dir_all(&dir).ok();
    }
}
