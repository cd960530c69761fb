//! The `motiongs` binary: the CLI with the built-in keyframe policies.

fn main() -> std::process::ExitCode {
    motiongs_cli::main_with(motiongs_slam::PolicyRegistry::default())
}
