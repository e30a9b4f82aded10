//! Writes random plausible screen number SEED (`springwatch_producer::random_screen`) as a screen
//! file, and its plant errors as a scenario's `[plant]` table:
//!
//!     cargo run --release -p springwatch-producer --example random_screen -- SEED screen.toml [plant.toml]

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (Some(seed), Some(screen_out)) = (args.first(), args.get(1)) else {
        return Err("usage: random_screen SEED SCREEN_OUT.toml [PLANT_OUT.toml]".into());
    };
    let draw = springwatch_producer::random_screen::draw(seed.parse()?)?;
    std::fs::write(screen_out, &draw.screen_toml)?;
    if let Some(plant_out) = args.get(2) {
        std::fs::write(plant_out, draw.plant_toml())?;
    }
    Ok(())
}
