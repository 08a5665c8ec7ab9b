//! What a run records about itself while it trains: `episodes` keeps the
//! finished episodes (the solved check over a `window`) and writes each to
//! `metrics.csv` (`csv`) and TensorBoard (`tensorboard`); `plot` draws
//! `rewards.png`; `progress` is the bar on stderr.

pub mod csv;
pub mod episodes;
pub mod plot;
pub mod progress;
pub mod tensorboard;
pub mod window;

pub use csv::{EpisodeRow, MetricsCsv};
pub use tensorboard::EventWriter;
