//! Pictures of the plant's world for the three NEAT cameras.
//!
//! [`Renderer`] ray-casts every pixel against the flat ground (plain CPU, no
//! GPU): the sky above the horizon, below it the ground, the road of
//! [`scene`] along the route, and the traffic light's board with the lamp of
//! its current phase lit. Because every camera is rigid on a vehicle that
//! stays level, the ground point each pixel sees is fixed in the vehicle
//! frame: those points are tabled once per view, and a frame only moves them
//! to the pose and looks up the road. A frame allocates nothing, and the same
//! pose always gives the same bytes.
//!
//! Images are RGB24, row-major, [`camera::VIEW_WIDTH_PX`] x
//! [`camera::VIEW_HEIGHT_PX`] for the official set-up
//! ([`CameraRig::neat`]).

pub mod camera;
pub mod scene;

pub use camera::{Camera, CameraRig, View};
pub use scene::{BoardPart, LightBoard, RoadIndex, Surface};

use crate::light::{LightPhase, TrafficLight};
use crate::plant::Plant;
use crate::route::Route;
use crate::PlantError;
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use neat_models::bev::EgoPointM;
use scene::CellCache;

/// Ground farther than this from a camera is drawn as haze, metres.
pub const FAR_M: f64 = 500.0;

/// Sky colour at the horizon.
pub const SKY_HORIZON_RGB: [u8; 3] = [196, 218, 236];
/// Sky colour straight up.
pub const SKY_ZENITH_RGB: [u8; 3] = [74, 128, 206];
/// Grass (before its per-metre texture).
pub const GRASS_RGB: [u8; 3] = [72, 118, 50];
/// Road surface.
pub const ASPHALT_RGB: [u8; 3] = [88, 88, 92];
/// Painted lines.
pub const PAINT_RGB: [u8; 3] = [236, 236, 230];
/// The light's housing (and its back).
pub const HOUSING_RGB: [u8; 3] = [28, 28, 30];
/// The light's pole.
pub const POLE_RGB: [u8; 3] = [96, 96, 100];
/// Lit lamps: red, yellow, green.
pub const LAMP_ON_RGB: [[u8; 3]; 3] = [[255, 36, 24], [255, 196, 0], [40, 232, 84]];
/// Dark lamps: red, yellow, green.
pub const LAMP_OFF_RGB: [[u8; 3]; 3] = [[64, 18, 16], [64, 52, 10], [14, 56, 24]];

/// What a pixel of a view sees, before the pose is known.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Texel {
    /// Above the horizon; `shade` 0 at the horizon, 255 straight up.
    Sky { shade: u8 },
    /// The ground point hit, vehicle frame, and its haze (0 clear, 255 full).
    Ground {
        forward_m: f32,
        left_m: f32,
        haze: u8,
    },
    /// Ground beyond [`FAR_M`].
    Far,
}

/// The vehicle pose (and light phase) a frame is rendered for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderPose {
    /// Rear-axle position, world frame, metres.
    pub position_m: Point2<f64>,
    /// Heading, radians counter-clockwise from world `+x`.
    pub yaw_rad: f64,
    /// What the light shows (`None`: no light, or drawn dark).
    pub light: Option<LightPhase>,
}

impl RenderPose {
    /// The plant's current pose and light phase.
    pub fn of(plant: &Plant) -> Self {
        Self {
            position_m: plant.state().position_m,
            yaw_rad: plant.state().yaw_rad,
            light: plant.tracking().light,
        }
    }

    fn vehicle_to_world(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(self.position_m.x, self.position_m.y, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.yaw_rad),
        )
    }
}

/// Buffers for the three views (RGB24 each).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CameraViews {
    /// Width of each view, pixels.
    pub width_px: u32,
    /// Height of each view, pixels.
    pub height_px: u32,
    /// Front, left, right (the [`View::ALL`] order), `width * height * 3` bytes each.
    pub rgb: [Vec<u8>; 3],
}

impl CameraViews {
    /// Black views of the given size.
    pub fn new(width_px: u32, height_px: u32) -> Self {
        let n = width_px as usize * height_px as usize * 3;
        Self {
            width_px,
            height_px,
            rgb: [vec![0; n], vec![0; n], vec![0; n]],
        }
    }

    /// The pixels of `view`.
    pub fn view(&self, view: View) -> &[u8] {
        &self.rgb[view.index()]
    }

    /// `view` as an image (a copy); `None` when its buffer does not hold
    /// `width_px * height_px` RGB pixels.
    pub fn to_rgb_image(&self, view: View) -> Option<image::RgbImage> {
        image::RgbImage::from_raw(self.width_px, self.height_px, self.view(view).to_vec())
    }
}

/// Renders the plant's world for a camera rig.
#[derive(Debug, Clone)]
pub struct Renderer {
    rig: CameraRig,
    cameras: [Camera; 3],
    tables: [Vec<Texel>; 3],
    road: RoadIndex,
    board: Option<LightBoard>,
}

fn lerp(a: [u8; 3], b: [u8; 3], t: u8) -> [u8; 3] {
    let t = t as u32;
    let mix = |x: u8, y: u8| ((x as u32 * (255 - t) + y as u32 * t + 127) / 255) as u8;
    [mix(a[0], b[0]), mix(a[1], b[1]), mix(a[2], b[2])]
}

/// Grass brightness varies per square metre, so that motion over it shows.
fn grass_at(p: Point2<f64>) -> [u8; 3] {
    let (ix, iy) = (p.x.floor() as i64, p.y.floor() as i64);
    let h = (ix.wrapping_mul(0x9E37_79B1) ^ iy.wrapping_mul(0x85EB_CA77)) as u64;
    let h = h ^ (h >> 29);
    let d = (h % 17) as i32 - 8;
    GRASS_RGB.map(|c| (c as i32 + d).clamp(0, 255) as u8)
}

impl Renderer {
    /// A renderer of `route` (and `light`) for `rig`.
    pub fn new(
        route: &Route,
        light: Option<&TrafficLight>,
        rig: CameraRig,
    ) -> Result<Self, PlantError> {
        rig.validate()?;
        let cameras = View::ALL.map(|v| Camera::new(&rig, v));
        let tables = cameras.map(|cam| Self::table(&cam));
        Ok(Self {
            rig,
            cameras,
            tables,
            road: RoadIndex::new(route, light),
            board: light.map(|l| LightBoard::new(route, l)),
        })
    }

    /// A renderer of the plant's route and light for the official NEAT rig.
    pub fn for_plant(plant: &Plant) -> Result<Self, PlantError> {
        Self::new(
            plant.route(),
            plant.light(),
            CameraRig::neat(plant.params()),
        )
    }

    fn table(cam: &Camera) -> Vec<Texel> {
        let (w, h) = cam.size_px;
        let origin = cam.camera_to_vehicle.translation.vector;
        let mut t = Vec::with_capacity(w as usize * h as usize);
        for v in 0..h {
            for u in 0..w {
                let dir = cam.camera_to_vehicle.rotation * cam.pixel_ray(u, v);
                let unit = dir.normalize();
                if unit.z >= -1e-9 {
                    t.push(Texel::Sky {
                        shade: (unit.z.clamp(0.0, 1.0) * 255.0).round() as u8,
                    });
                    continue;
                }
                let k = origin.z / -dir.z;
                let dist = (dir * k).norm();
                if dist > FAR_M {
                    t.push(Texel::Far);
                    continue;
                }
                let hit = origin + dir * k;
                let haze = ((dist / FAR_M).powi(2) * 255.0).round() as u8;
                t.push(Texel::Ground {
                    forward_m: hit.x as f32,
                    left_m: hit.y as f32,
                    haze,
                });
            }
        }
        t
    }

    /// The camera rig.
    pub fn rig(&self) -> &CameraRig {
        &self.rig
    }

    /// The camera of `view`.
    pub fn camera(&self, view: View) -> &Camera {
        &self.cameras[view.index()]
    }

    /// The road's index (what lies on the ground where).
    pub fn road(&self) -> &RoadIndex {
        &self.road
    }

    /// The traffic light's board, when there is a light.
    pub fn light_board(&self) -> Option<&LightBoard> {
        self.board.as_ref()
    }

    /// Pixel of a world point (metres, `z` up) in `view` at `pose`, `None`
    /// when it is behind the camera. It may lie outside the image.
    pub fn project_world(
        &self,
        view: View,
        pose: &RenderPose,
        p_m: &Point3<f64>,
    ) -> Option<Point2<f64>> {
        let p_vehicle = pose.vehicle_to_world().inverse_transform_point(p_m);
        self.camera(view).project_vehicle(&p_vehicle)
    }

    /// Pixel of a ground point given in the NEAT ego frame (x right, y
    /// forward negative, origin at the rear axle) in `view`.
    pub fn project_ego(&self, view: View, p: EgoPointM) -> Option<Point2<f64>> {
        let p_vehicle = Point3::new(-(p.y as f64), -(p.x as f64), 0.0);
        self.camera(view).project_vehicle(&p_vehicle)
    }

    /// Renders the three views at `pose` into `views` (allocation-free when
    /// `views` has the rig's size).
    pub fn render(&self, pose: &RenderPose, views: &mut CameraViews) -> Result<(), PlantError> {
        for v in View::ALL {
            self.render_view(v, pose, &mut views.rgb[v.index()])?;
        }
        Ok(())
    }

    /// Renders the three views of the plant's current pose into `views`.
    pub fn render_plant(&self, plant: &Plant, views: &mut CameraViews) -> Result<(), PlantError> {
        self.render(&RenderPose::of(plant), views)
    }

    /// Renders `view` at `pose` into `out` (RGB24, row-major, the rig's size).
    /// A pose anywhere, on or off the map, gives a picture.
    pub fn render_view(
        &self,
        view: View,
        pose: &RenderPose,
        out: &mut [u8],
    ) -> Result<(), PlantError> {
        let expected = self.rig.width_px as usize * self.rig.height_px as usize * 3;
        if out.len() != expected {
            return Err(PlantError::Render(format!(
                "{view:?} view buffer holds {} bytes, {}x{} RGB24 needs {expected}",
                out.len(),
                self.rig.width_px,
                self.rig.height_px
            )));
        }
        let (s, c) = pose.yaw_rad.sin_cos();
        let mut cache = CellCache::default();
        for (px, texel) in out.chunks_exact_mut(3).zip(&self.tables[view.index()]) {
            let rgb = match *texel {
                Texel::Sky { shade } => lerp(SKY_HORIZON_RGB, SKY_ZENITH_RGB, shade),
                Texel::Far => SKY_HORIZON_RGB,
                Texel::Ground {
                    forward_m,
                    left_m,
                    haze,
                } => {
                    let (f, l) = (forward_m as f64, left_m as f64);
                    let p = Point2::new(
                        pose.position_m.x + f * c - l * s,
                        pose.position_m.y + f * s + l * c,
                    );
                    let base = match self.road.surface(p, &mut cache) {
                        Surface::Grass => grass_at(p),
                        Surface::Asphalt => ASPHALT_RGB,
                        Surface::Paint => PAINT_RGB,
                    };
                    lerp(base, SKY_HORIZON_RGB, haze)
                }
            };
            px.copy_from_slice(&rgb);
        }
        if let Some(board) = &self.board {
            self.draw_board(view, pose, board, out);
        }
        Ok(())
    }

    /// Ray-casts the pixels that may see the light's board.
    fn draw_board(&self, view: View, pose: &RenderPose, board: &LightBoard, out: &mut [u8]) {
        let cam = self.camera(view);
        let world_to_cam = (pose.vehicle_to_world() * cam.camera_to_vehicle).inverse();
        let (w, h) = cam.size_px;
        let corners = board.corners_m().map(|p| world_to_cam.transform_point(&p));
        let in_front = corners.iter().filter(|p| p.z > 1e-3).count();
        if in_front == 0 {
            return;
        }
        // With a corner behind the camera the board's outline is unbounded in
        // the image: test every pixel.
        let (mut u0, mut v0, mut u1, mut v1) = (0.0f64, 0.0f64, w as f64, h as f64);
        if in_front == 4 {
            (u0, v0, u1, v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
            for p in corners.iter().filter_map(|p| cam.project_camera(p)) {
                (u0, v0, u1, v1) = (u0.min(p.x), v0.min(p.y), u1.max(p.x), v1.max(p.y));
            }
        }
        let clamp_u = |x: f64| x.clamp(0.0, w as f64) as u32;
        let clamp_v = |x: f64| x.clamp(0.0, h as f64) as u32;
        let (u0, u1, v0, v1) = (
            clamp_u(u0),
            clamp_u(u1.ceil()),
            clamp_v(v0),
            clamp_v(v1.ceil()),
        );
        let origin = world_to_cam.transform_point(&board.foot_m);
        let across = world_to_cam.transform_vector(&board.across);
        let up = world_to_cam.transform_vector(&Vector3::z());
        let normal = world_to_cam.transform_vector(&board.normal);
        // The camera sees the board's face when it is on the normal's side.
        let facing = normal.dot(&(-origin.coords)) > 0.0;
        let lit = match pose.light {
            Some(LightPhase::Red) => Some(0u8),
            Some(LightPhase::Green) => Some(2u8),
            None => None,
        };
        for v in v0..v1 {
            for u in u0..u1 {
                let ray = cam.pixel_ray(u, v);
                let denom = normal.dot(&ray);
                if denom.abs() < 1e-12 {
                    continue;
                }
                let t = normal.dot(&origin.coords) / denom;
                if t <= 0.0 {
                    continue;
                }
                let rel = ray * t - origin.coords;
                let Some(part) = LightBoard::part_at(rel.dot(&across), rel.dot(&up)) else {
                    continue;
                };
                let rgb = match part {
                    BoardPart::Pole => POLE_RGB,
                    BoardPart::Lamp(k) if facing => {
                        if lit == Some(k) {
                            LAMP_ON_RGB[k as usize]
                        } else {
                            LAMP_OFF_RGB[k as usize]
                        }
                    }
                    BoardPart::Lamp(_) | BoardPart::Housing => HOUSING_RGB,
                };
                let i = (v as usize * w as usize + u as usize) * 3;
                out[i..i + 3].copy_from_slice(&rgb);
            }
        }
    }
}
