//! `portrait-service` binary: `serve` runs the job service, `plan` runs the pipeline offline.

fn main() -> anyhow::Result<()> {
    portrait_service::main()
}
