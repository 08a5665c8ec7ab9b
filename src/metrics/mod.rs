//! What a run records about itself while it trains. `csv` writes one row per
//! episode to `metrics.csv`.

pub mod csv;

pub use csv::{EpisodeRow, MetricsCsv};
