//! `[simulation]`: run-wide settings.

use super::table::section;

section! {
    /// `[simulation]`: run-wide settings.
    [simulation] SimulationSection {
        name: String = "jeans".to_owned(), rule Any,
            "run name, used in logs and snapshot metadata";
        threads: usize = 0, rule Any,
            "worker threads; 0 = all cores";
    }
}
