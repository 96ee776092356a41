//! Writes the seeded weight set as safetensors without building the whole
//! `neat-rt` binary: `cargo run -p neat-export --example save_seeded -- SEED FILE`.
//! Same bytes as `neat-rt export --seed SEED --save-weights FILE`.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(seed), Some(file)) = (args.get(1), args.get(2)) else {
        return Err("usage: save_seeded SEED FILE".into());
    };
    let cfg = neat_models::NeatConfig::default();
    let w = neat_export::WeightSet::seeded(seed.parse()?, &cfg)?;
    w.save_safetensors(std::path::Path::new(file))?;
    println!("{file}: seed {seed}");
    Ok(())
}
