//! `[tree]`: the neighbour tree.

use jeans::tree::SplitRule;

use super::table::section;

section! {
    /// `[tree]`: the neighbour tree.
    [tree] TreeSection {
        leaf_size: usize = jeans::tree::DEFAULT_LEAF_SIZE, rule Int("in [1, 1024]"),
            "maximum particles per tree leaf, {range}";
        split: String = "midpoint".to_owned(), rule OneOf(&SplitRule::NAMES),
            "{names}";
    }
}

impl TreeSection {
    /// The split rule of `split` (names were checked when the file was read).
    pub fn split_rule(&self) -> Result<SplitRule, String> {
        SplitRule::from_name(&self.split)
            .ok_or_else(|| format!("[tree] split = {:?}: unknown split rule", self.split))
    }
}
