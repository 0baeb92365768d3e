//! `[output]`: snapshots and checkpoints.

use super::table::section;

section! {
    /// `[output]`: snapshots and checkpoints.
    [output] OutputSection {
        directory: String = "output".to_owned(), rule Any,
            "output directory";
        snapshot_interval: f64 = 0.05, dim Time, rule Real("> 0"),
            "simulated time between snapshots, {range}";
        snapshot_prefix: String = "snapshot".to_owned(), rule Any,
            "snapshot file name prefix";
        checkpoint_every_steps: u64 = 0, rule Any,
            "steps between checkpoints (checkpoint.jeans in the output folder); 0 = by wall time only";
        checkpoint_every_minutes: f64 = 30.0, rule Real(">= 0"),
            "wall-clock minutes between checkpoints, {range}; 0 = by steps only (one is always written at the end and on SIGINT/SIGTERM)";
    }
}
