//! Registers two point cloud files with the bundled weights and prints the 4×4 transform.
//!
//! `cargo run --release -p sgnet --example register -- SRC TGT`

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [src, tgt] = args.as_slice() else {
        return Err("usage: register SRC TGT (point cloud files: .ply .pcd .npy .bin .xyz ...)".into());
    };
    let reg = sgnet::Registrar::new()?;
    let res = reg.register(&sgnet::read_cloud(src)?, &sgnet::read_cloud(tgt)?)?;
    for row in res.matrix() {
        println!("{:>12.8} {:>12.8} {:>12.8} {:>12.8}", row[0], row[1], row[2], row[3]);
    }
    println!("confidence {:.3}, status {}", res.confidence, res.status.as_str());
    if let Some(why) = res.status.reason() {
        println!("registration failed: {why}");
    }
    Ok(())
}
