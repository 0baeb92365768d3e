//! docs/parameters.md shows the complete parameter file `jeans params` prints: every key,
//! its default and its comment (the key-by-key check in params.rs misses a stale comment,
//! such as a list of problems without the newest one).

use jeans_io::params::RunParams;

#[test]
fn parameters_doc_block_is_the_default_file() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/parameters.md");
    let doc = std::fs::read_to_string(path).unwrap();
    let start = doc.find("```toml\n").expect("a ```toml block") + "```toml\n".len();
    let len = doc[start..].find("```").expect("the block ends");
    let expected = RunParams::default().to_toml_string();
    assert!(
        doc[start..start + len] == expected,
        "docs/parameters.md is out of date; its ```toml block must be the output of `jeans params`:\n{expected}"
    );
}
