use super::*;

/// The built-in default and examples/collapse/params.toml describe the same run (apart
/// from the output folder).
#[test]
fn builtin_default_is_the_collapse_example() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../examples/collapse/params.toml");
    let mut example = RunParams::from_file(&path).unwrap();
    example.output.directory = "output".into();
    assert_eq!(example, RunParams::builtin_default());
}

/// docs/parameters.md holds `jeans params`'s output (every key with its doc and default,
/// from the same table), so the documentation cannot fall behind.
#[test]
fn parameters_doc_is_the_generated_list() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/parameters.md");
    let doc = std::fs::read_to_string(&path).expect("docs/parameters.md exists");
    let start = doc.find("```toml\n").expect("a toml block") + "```toml\n".len();
    let end = start + doc[start..].find("```").expect("the block's end");
    assert_eq!(
        &doc[start..end],
        RunParams::default().to_toml_string(),
        "docs/parameters.md: regenerate its toml block with `jeans params`"
    );
}
