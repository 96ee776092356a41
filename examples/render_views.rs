//! Rendered views of the demo's world as a frame set for `neat-rt export
//! --precision int8 --calibration DIR` (the names `plant --render-out` writes),
//! without a CAN bus: poses every `STEP_M` metres along the route's first
//! straight, the light red and green in turn.
//!
//!     cargo run --release --example render_views -- DIR [FRAMES [STEP_M [START_M]]]

use neat_plant::{
    CameraViews, LightPhase, Plant, PlantConfig, RenderPose, Renderer, Route, TrafficLight,
    VehicleParams, View,
};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let dir =
        std::path::PathBuf::from(args.get(1).ok_or_else(|| {
            anyhow::anyhow!("usage: render_views DIR [FRAMES [STEP_M [START_M]]]")
        })?);
    let frames: usize = args.get(2).map_or(Ok(24), |a| a.parse())?;
    let step_m: f64 = args.get(3).map_or(Ok(2.0), |a| a.parse())?;
    let start_m: f64 = args.get(4).map_or(Ok(0.0), |a| a.parse())?;
    let plant = Plant::new(
        VehicleParams::default(),
        PlantConfig::default(),
        Route::parse_spec("straight:60,left:25:90,straight:150")?,
        Some(TrafficLight::parse_spec("45@red:12,green:1000")?),
    )?;
    let r = Renderer::for_plant(&plant)?;
    std::fs::create_dir_all(&dir)?;
    let mut views = CameraViews::new(r.rig().width_px, r.rig().height_px);
    for i in 0..frames {
        let pose = RenderPose {
            position_m: nalgebra::Point2::new(0.0, start_m + step_m * i as f64),
            yaw_rad: std::f64::consts::FRAC_PI_2,
            light: Some(if i % 2 == 0 {
                LightPhase::Red
            } else {
                LightPhase::Green
            }),
        };
        r.render(&pose, &mut views)?;
        for view in View::ALL {
            let name = view.name();
            let img = views
                .to_rgb_image(view)
                .ok_or_else(|| anyhow::anyhow!("view buffer size"))?;
            img.save(dir.join(format!("{name}-f{i:04}.png")))?;
        }
    }
    println!("{frames} frame sets in {}", dir.display());
    Ok(())
}
