//! `robot-agent` binary: `serve` runs the gRPC agent, `plan` plans a drawing offline.

fn main() -> anyhow::Result<()> {
    robot_agent::main()
}
