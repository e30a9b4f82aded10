//! Dumps a simulated scenario as raw little-endian records for offline analysis:
//! per sample 12 × f32 acceleration, f64 tach angle, f32 tach speed (60 bytes); and a truth CSV.

use std::io::Write;

use springwatch_model::ScreenParams;
use springwatch_producer::{PlantSim, Scenario};
use springwatch_wire::SensorFrame;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let screen = ScreenParams::load(std::path::Path::new(&args[1]))?;
    let scenario = Scenario::load(std::path::Path::new(&args[2]))?;
    let out = &args[3];
    let mut sim = PlantSim::new(&screen, &scenario)?;
    let mut frame = SensorFrame::boxed_zeroed();
    let mut bin = std::io::BufWriter::new(std::fs::File::create(format!("{out}.bin"))?);
    let mut csv = std::io::BufWriter::new(std::fs::File::create(format!("{out}.truth.csv"))?);
    while let Some(t) = sim.fill_frame(&mut frame)? {
        for i in 0..frame.len() {
            for c in 0..12 {
                bin.write_all(&frame.accel_m_s2[i][c].to_le_bytes())?;
            }
            bin.write_all(&frame.tach_angle_rad[i].to_le_bytes())?;
            bin.write_all(&frame.tach_speed_rad_s[i].to_le_bytes())?;
        }
        writeln!(
            csv,
            "{},{},{}",
            t.t_end_s,
            t.load_mass_kg,
            t.stiffness_n_per_m
                .iter()
                .map(|k| k.to_string())
                .collect::<Vec<_>>()
                .join(",")
        )?;
    }
    Ok(())
}
