//! Decoding cost of a bag's frames (see BENCHMARKS.md, "ROS bags").
fn main() {
    divan::main();
}
