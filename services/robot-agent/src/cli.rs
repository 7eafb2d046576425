//! Command line.
pub fn main() -> anyhow::Result<()> {
    Ok(())
}
