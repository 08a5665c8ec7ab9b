//! What a run records about itself while it trains. `csv` writes one row per
//! episode to `metrics.csv`.

pub mod csv;
pub mod episodes;
pub mod plot;
pub mod progress;
pub mod tensorboard;

pub use csv::{EpisodeRow, MetricsCsv};
pub use tensorboard::EventWriter;
