//! The camera rig: three pinhole cameras fixed to the vehicle.
//!
//! Frames (all right-handed, metres):
//! - vehicle frame: origin on the ground under the rear axle (the plant's
//!   reference point), `x` forward, `y` left, `z` up;
//! - camera frame (OpenCV convention): `x` right, `y` down, `z` along the
//!   optical axis.
//!
//! A view's yaw follows the official agent's sensor list (CARLA convention:
//! positive yaw turns the camera to the right), its pitch turns it up.

use crate::error::{param, PlantError};
use crate::vehicle::VehicleParams;
use nalgebra::{Isometry3, Matrix3, Point2, Point3, Rotation3, Translation3, UnitQuaternion};

/// Image width of one view, pixels (official NEAT camera).
pub const VIEW_WIDTH_PX: u32 = 400;
/// Image height of one view, pixels (official NEAT camera).
pub const VIEW_HEIGHT_PX: u32 = 300;
/// Horizontal field of view, degrees (official NEAT camera).
pub const VIEW_FOV_DEG: f64 = 100.0;
/// Camera mounting point ahead of the vehicle centre, metres (official agent `x`).
pub const CAMERA_AHEAD_OF_CENTRE_M: f64 = 1.3;
/// Camera height above the ground, metres (official agent `z`).
pub const CAMERA_HEIGHT_M: f64 = 2.3;
/// Yaw of the left view, degrees (official agent).
pub const LEFT_YAW_DEG: f64 = -60.0;
/// Yaw of the right view, degrees (official agent).
pub const RIGHT_YAW_DEG: f64 = 60.0;

/// One of the three views, in the order NEAT stacks them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum View {
    /// Yaw 0.
    Front,
    /// Yaw -60 deg.
    Left,
    /// Yaw +60 deg.
    Right,
}

impl View {
    /// The three views: front, left, right.
    pub const ALL: [View; 3] = [View::Front, View::Left, View::Right];

    /// The view's name in file names and logs: `front`, `left`, `right`.
    pub fn name(self) -> &'static str {
        match self {
            View::Front => "front",
            View::Left => "left",
            View::Right => "right",
        }
    }

    /// Index into [`View::ALL`].
    pub fn index(self) -> usize {
        match self {
            View::Front => 0,
            View::Left => 1,
            View::Right => 2,
        }
    }
}

/// Where the cameras sit and how they see.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraRig {
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Horizontal field of view, degrees.
    pub fov_deg: f64,
    /// Mounting point ahead of the rear axle, metres.
    pub ahead_of_rear_axle_m: f64,
    /// Mounting height above the ground, metres.
    pub height_m: f64,
    /// Pitch of every view, degrees, positive up.
    pub pitch_deg: f64,
    /// Yaw of the front, left and right view, degrees, positive right.
    pub yaw_deg: [f64; 3],
}

impl CameraRig {
    /// The official NEAT set-up on a vehicle whose centre lies half a
    /// wheelbase ahead of the rear axle.
    pub fn neat(params: &VehicleParams) -> Self {
        Self {
            width_px: VIEW_WIDTH_PX,
            height_px: VIEW_HEIGHT_PX,
            fov_deg: VIEW_FOV_DEG,
            ahead_of_rear_axle_m: 0.5 * params.wheelbase_m + CAMERA_AHEAD_OF_CENTRE_M,
            height_m: CAMERA_HEIGHT_M,
            pitch_deg: 0.0,
            yaw_deg: [0.0, LEFT_YAW_DEG, RIGHT_YAW_DEG],
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<(), PlantError> {
        for (field, v) in [("width_px", self.width_px), ("height_px", self.height_px)] {
            if !(1..=4096).contains(&v) {
                return Err(param(field, v, "must be in 1..=4096"));
            }
        }
        if !(self.fov_deg.is_finite() && self.fov_deg > 1.0 && self.fov_deg < 170.0) {
            return Err(param(
                "fov_deg",
                self.fov_deg,
                "must be in (1, 170) degrees",
            ));
        }
        if !(self.height_m.is_finite() && self.height_m > 0.0 && self.height_m <= 100.0) {
            return Err(param("height_m", self.height_m, "must be in (0, 100] m"));
        }
        if !(self.ahead_of_rear_axle_m.is_finite() && self.ahead_of_rear_axle_m.abs() <= 100.0) {
            return Err(param(
                "ahead_of_rear_axle_m",
                self.ahead_of_rear_axle_m,
                "must be within +-100 m",
            ));
        }
        if !(self.pitch_deg.is_finite() && self.pitch_deg.abs() < 89.0) {
            return Err(param(
                "pitch_deg",
                self.pitch_deg,
                "must be within +-89 degrees",
            ));
        }
        for (field, v) in [
            ("yaw_deg[0]", self.yaw_deg[0]),
            ("yaw_deg[1]", self.yaw_deg[1]),
            ("yaw_deg[2]", self.yaw_deg[2]),
        ] {
            if !(v.is_finite() && v.abs() <= 180.0) {
                return Err(param(field, v, "must be within +-180 degrees"));
            }
        }
        Ok(())
    }
}

/// One pinhole camera: intrinsics and its pose on the vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Focal length, pixels (square pixels).
    pub focal_px: f64,
    /// Principal point, pixels (the image centre).
    pub centre_px: Point2<f64>,
    /// Image size, pixels.
    pub size_px: (u32, u32),
    /// Camera frame to vehicle frame.
    pub camera_to_vehicle: Isometry3<f64>,
}

impl Camera {
    /// The camera of `view` on `rig`.
    pub fn new(rig: &CameraRig, view: View) -> Self {
        let yaw = rig.yaw_deg[view.index()].to_radians();
        let pitch = rig.pitch_deg.to_radians();
        // Optical axis, right and down in the vehicle frame (positive yaw
        // turns towards -y, positive pitch towards +z).
        let (sy, cy) = yaw.sin_cos();
        let (sp, cp) = pitch.sin_cos();
        let forward = nalgebra::Vector3::new(cp * cy, -cp * sy, sp);
        let right = nalgebra::Vector3::new(-sy, -cy, 0.0);
        let down = forward.cross(&right);
        let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[right, down, forward]));
        let camera_to_vehicle = Isometry3::from_parts(
            Translation3::new(rig.ahead_of_rear_axle_m, 0.0, rig.height_m),
            UnitQuaternion::from_rotation_matrix(&rot),
        );
        let half_fov = 0.5 * rig.fov_deg.to_radians();
        Self {
            focal_px: 0.5 * rig.width_px as f64 / half_fov.tan(),
            centre_px: Point2::new(0.5 * rig.width_px as f64, 0.5 * rig.height_px as f64),
            size_px: (rig.width_px, rig.height_px),
            camera_to_vehicle,
        }
    }

    /// Pixel coordinates (continuous; pixel `(u, v)` covers `[u, u+1) x [v, v+1)`)
    /// of a point in the vehicle frame, `None` when it is not in front of the camera.
    pub fn project_vehicle(&self, p_m: &Point3<f64>) -> Option<Point2<f64>> {
        self.project_camera(&self.camera_to_vehicle.inverse_transform_point(p_m))
    }

    /// Pixel coordinates of a point in the camera frame (`None` behind it).
    pub fn project_camera(&self, c: &Point3<f64>) -> Option<Point2<f64>> {
        if c.z <= 1e-6 {
            return None;
        }
        Some(Point2::new(
            self.centre_px.x + self.focal_px * c.x / c.z,
            self.centre_px.y + self.focal_px * c.y / c.z,
        ))
    }

    /// The ray through the centre of pixel `(u, v)`, camera frame, `z = 1`.
    pub fn pixel_ray(&self, u: u32, v: u32) -> nalgebra::Vector3<f64> {
        nalgebra::Vector3::new(
            (u as f64 + 0.5 - self.centre_px.x) / self.focal_px,
            (v as f64 + 0.5 - self.centre_px.y) / self.focal_px,
            1.0,
        )
    }
}
