//! The camera views of the plant's world: determinism, geometry against the
//! pinhole model of the official rig, what each view sees, the light's lamps,
//! bounds, and no allocation per frame.

use nalgebra::{Point2, Point3};
use neat_alloc_counter::counted;
use neat_plant::render::camera::{CAMERA_HEIGHT_M, VIEW_FOV_DEG, VIEW_HEIGHT_PX, VIEW_WIDTH_PX};
use neat_plant::render::scene::{
    EDGE_LINE_INSET_M, LIGHT_CENTRE_HEIGHT_M, LIGHT_OUTSIDE_ROAD_M, LIGHT_PAST_STOP_LINE_M,
    ROAD_HALF_WIDTH_M,
};
use neat_plant::render::{
    CameraRig, ASPHALT_RGB, LAMP_OFF_RGB, LAMP_ON_RGB, PAINT_RGB, SKY_HORIZON_RGB,
};
use neat_plant::{
    CameraViews, LightPhase, Plant, PlantConfig, RenderPose, Renderer, Route, TrafficLight,
    VehicleParams, View,
};
use std::f64::consts::FRAC_PI_2;

#[global_allocator]
static ALLOC: neat_alloc_counter::CountingAlloc = neat_alloc_counter::CountingAlloc;

const W: usize = VIEW_WIDTH_PX as usize;
const H: usize = VIEW_HEIGHT_PX as usize;

/// Focal length of the official camera, pixels, from its field of view.
fn focal_px() -> f64 {
    0.5 * W as f64 / (0.5 * VIEW_FOV_DEG.to_radians()).tan()
}

fn pixel(views: &CameraViews, view: View, u: usize, v: usize) -> [u8; 3] {
    let i = (v * W + u) * 3;
    let p = &views.view(view)[i..i + 3];
    [p[0], p[1], p[2]]
}

fn near(a: [u8; 3], b: [u8; 3], tol: i32) -> bool {
    a.iter()
        .zip(b)
        .all(|(x, y)| (*x as i32 - y as i32).abs() <= tol)
}

/// A straight road north from the origin, a light at 100 m.
fn straight_plant(phase: LightPhase) -> Plant {
    let light = TrafficLight::parse_spec(match phase {
        LightPhase::Red => "100@red:1000",
        LightPhase::Green => "100@green:1000",
    })
    .unwrap();
    Plant::new(
        VehicleParams::default(),
        PlantConfig::default(),
        Route::straight(400.0).unwrap(),
        Some(light),
    )
    .unwrap()
}

fn north_at(y_m: f64, phase: Option<LightPhase>) -> RenderPose {
    RenderPose {
        position_m: Point2::new(0.0, y_m),
        yaw_rad: FRAC_PI_2,
        light: phase,
    }
}

fn render(r: &Renderer, pose: &RenderPose) -> CameraViews {
    let mut views = CameraViews::new(VIEW_WIDTH_PX, VIEW_HEIGHT_PX);
    r.render(pose, &mut views).unwrap();
    views
}

#[test]
fn the_same_pose_gives_the_same_bytes() {
    let plant = straight_plant(LightPhase::Red);
    let r = Renderer::for_plant(&plant).unwrap();
    let pose = RenderPose {
        position_m: Point2::new(0.7, 83.2),
        yaw_rad: FRAC_PI_2 + 0.1,
        light: Some(LightPhase::Red),
    };
    let a = render(&r, &pose);
    let b = render(&r.clone(), &pose);
    assert_eq!(a, b);
    // ... and a different pose gives a different picture.
    let c = render(&r, &north_at(83.7, Some(LightPhase::Red)));
    assert_ne!(a.view(View::Front), c.view(View::Front));
    // The plant's own pose is the same as its RenderPose.
    let mut from_plant = CameraViews::new(VIEW_WIDTH_PX, VIEW_HEIGHT_PX);
    r.render_plant(&plant, &mut from_plant).unwrap();
    assert_eq!(from_plant, render(&r, &RenderPose::of(&plant)));
}

#[test]
fn a_ground_point_lands_on_the_pinhole_pixel() {
    let plant = straight_plant(LightPhase::Green);
    let r = Renderer::for_plant(&plant).unwrap();
    let rig = CameraRig::neat(plant.params());
    let pose = north_at(20.0, None);
    let f = focal_px();
    // 10 m ahead of the front camera, on the centre line and on the right
    // edge line: u = cx + f x / z, v = cy + f h / z.
    let ahead_m = 10.0;
    let cam_y = 20.0 + rig.ahead_of_rear_axle_m;
    let edge_x = ROAD_HALF_WIDTH_M - EDGE_LINE_INSET_M;
    for (x_m, want_rgb) in [(0.0, ASPHALT_RGB), (edge_x, PAINT_RGB)] {
        let p = r
            .project_world(View::Front, &pose, &Point3::new(x_m, cam_y + ahead_m, 0.0))
            .unwrap();
        let want_u = 0.5 * W as f64 + f * x_m / ahead_m;
        let want_v = 0.5 * H as f64 + f * CAMERA_HEIGHT_M / ahead_m;
        assert!(
            (p.x - want_u).abs() < 1e-9 && (p.y - want_v).abs() < 1e-9,
            "{p:?} vs ({want_u}, {want_v})"
        );
        let views = render(&r, &pose);
        let got = pixel(&views, View::Front, p.x as usize, p.y as usize);
        assert!(
            near(got, want_rgb, 2),
            "x {x_m} m: {got:?}, want {want_rgb:?}"
        );
    }
    // Behind the camera there is no pixel.
    assert!(r
        .project_world(View::Front, &pose, &Point3::new(0.0, 10.0, 0.0))
        .is_none());
}

/// Road pixels (asphalt or paint) of row `v` of `view`.
fn road_span(views: &CameraViews, view: View, v: usize) -> Option<(usize, usize)> {
    let road: Vec<usize> = (0..W)
        .filter(|&u| {
            let p = pixel(views, view, u, v);
            near(p, ASPHALT_RGB, 6) || near(p, PAINT_RGB, 6)
        })
        .collect();
    Some((*road.first()?, *road.last()?))
}

#[test]
fn on_the_centre_line_the_road_is_centred_in_the_front_view() {
    let plant = straight_plant(LightPhase::Green);
    let r = Renderer::for_plant(&plant).unwrap();
    let views = render(&r, &north_at(30.0, None));
    // Rows from just below the horizon to the bottom: the road is symmetric.
    for v in [170, 200, 250, 299] {
        let (a, b) = road_span(&views, View::Front, v).expect("road in the row");
        let mid = 0.5 * (a + b) as f64 + 0.5;
        assert!((mid - 0.5 * W as f64).abs() <= 1.0, "row {v}: {a}..{b}");
    }
    // Above the horizon is sky.
    assert!(near(
        pixel(&views, View::Front, 200, 149),
        SKY_HORIZON_RGB,
        4
    ));
    // Off to the right the road is shifted left in the image.
    let shifted = render(
        &r,
        &RenderPose {
            position_m: Point2::new(2.0, 30.0),
            ..north_at(30.0, None)
        },
    );
    let (a, b) = road_span(&shifted, View::Front, 250).unwrap();
    assert!((a + b) / 2 < W / 2 - 10, "{a}..{b}");
}

#[test]
fn the_side_views_look_sideways() {
    let plant = straight_plant(LightPhase::Green);
    let r = Renderer::for_plant(&plant).unwrap();
    // On the centre line the left view is the right view mirrored (grass
    // texture aside): the road lies in the inner half of each.
    let views = render(&r, &north_at(30.0, None));
    let v = 200;
    let (la, lb) = road_span(&views, View::Left, v).expect("road in the left view");
    let (ra, rb) = road_span(&views, View::Right, v).expect("road in the right view");
    assert!(la > W / 2 && lb == W - 1, "left view road {la}..{lb}");
    assert!(ra == 0 && rb < W / 2, "right view road {ra}..{rb}");
    assert!((la as i64 - (W - 1 - rb) as i64).abs() <= 1, "{la} vs {rb}");
    // Turned 60 deg to the right of the road with the cameras over the
    // centre line, the left camera looks along it: the road is centred in
    // the left view.
    let yaw = FRAC_PI_2 - 60f64.to_radians();
    let ahead = CameraRig::neat(plant.params()).ahead_of_rear_axle_m;
    let turned = RenderPose {
        position_m: Point2::new(-ahead * yaw.cos(), 30.0),
        yaw_rad: yaw,
        light: None,
    };
    let views = render(&r, &turned);
    let (a, b) = road_span(&views, View::Left, 250).unwrap();
    let mid = 0.5 * (a + b) as f64 + 0.5;
    assert!((mid - 0.5 * W as f64).abs() <= 3.0, "{a}..{b}");
}

fn count(views: &CameraViews, view: View, rgb: [u8; 3]) -> usize {
    views
        .view(view)
        .chunks_exact(3)
        .filter(|p| p == &rgb)
        .count()
}

#[test]
fn the_lit_lamp_shows_the_light_phase() {
    let plant = straight_plant(LightPhase::Red);
    let r = Renderer::for_plant(&plant).unwrap();
    // 10 m before the stop line: the light is ahead and to the right.
    let light_y = 100.0 + LIGHT_PAST_STOP_LINE_M;
    let light_x = ROAD_HALF_WIDTH_M + LIGHT_OUTSIDE_ROAD_M;
    let lamp_pixel = |pose: &RenderPose, view: View, lamp: f64| {
        let p = r
            .project_world(
                view,
                pose,
                &Point3::new(light_x, light_y, LIGHT_CENTRE_HEIGHT_M + lamp),
            )
            .unwrap();
        (p.x as usize, p.y as usize)
    };
    let spacing = neat_plant::render::scene::LAMP_SPACING_M;
    for (phase, lit, dark) in [(LightPhase::Red, 0, 2), (LightPhase::Green, 2, 0)] {
        let pose = north_at(90.0, Some(phase));
        let views = render(&r, &pose);
        for view in [View::Front, View::Right] {
            let (u, v) = lamp_pixel(&pose, view, spacing * (1 - lit) as f64);
            assert_eq!(
                pixel(&views, view, u, v),
                LAMP_ON_RGB[lit as usize],
                "{phase:?} {view:?}"
            );
            let (u, v) = lamp_pixel(&pose, view, spacing * (1 - dark) as f64);
            assert_eq!(pixel(&views, view, u, v), LAMP_OFF_RGB[dark as usize]);
            assert!(count(&views, view, LAMP_ON_RGB[lit as usize]) > 4);
            assert_eq!(count(&views, view, LAMP_ON_RGB[dark as usize]), 0);
        }
        // The left camera does not see it.
        for rgb in LAMP_ON_RGB.iter().chain(&LAMP_OFF_RGB) {
            assert_eq!(count(&views, View::Left, *rgb), 0);
        }
    }
    // Past the light, looking back is not possible: nothing of it is lit.
    let views = render(&r, &north_at(110.0, Some(LightPhase::Red)));
    for view in View::ALL {
        assert_eq!(count(&views, view, LAMP_ON_RGB[0]), 0, "{view:?}");
    }
}

#[test]
fn any_pose_renders_and_bad_buffers_are_refused() {
    let plant = straight_plant(LightPhase::Red);
    let r = Renderer::for_plant(&plant).unwrap();
    let mut views = CameraViews::new(VIEW_WIDTH_PX, VIEW_HEIGHT_PX);
    for (x, y, yaw) in [
        (1e7, -1e7, 0.3),
        (-3e9, 2e12, 1e3),
        (f64::MAX, f64::MIN, -1e300),
        (f64::NAN, 0.0, f64::INFINITY),
        (5.0, 100.5, -FRAC_PI_2),
    ] {
        let pose = RenderPose {
            position_m: Point2::new(x, y),
            yaw_rad: yaw,
            light: Some(LightPhase::Red),
        };
        r.render(&pose, &mut views).unwrap();
    }
    let mut short = vec![0u8; 100];
    let e = r
        .render_view(View::Left, &north_at(0.0, None), &mut short)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("Left") && e.contains("360000") && e.contains("100"),
        "{e}"
    );
    let mut bad = CameraRig::neat(&VehicleParams::default());
    bad.fov_deg = 180.0;
    let e = Renderer::new(plant.route(), None, bad)
        .unwrap_err()
        .to_string();
    assert!(e.contains("fov_deg"), "{e}");
}

#[test]
fn a_frame_does_not_allocate() {
    let route = Route::parse_spec("straight:30,left:20:90,straight:40").unwrap();
    // The instrument works.
    let (_, n) = counted(|| route.clone());
    assert!(n > 0);
    let light = TrafficLight::parse_spec("25@red:5,green:5,repeat").unwrap();
    let plant = Plant::new(
        VehicleParams::default(),
        PlantConfig::default(),
        route,
        Some(light),
    )
    .unwrap();
    let r = Renderer::for_plant(&plant).unwrap();
    let mut views = CameraViews::new(VIEW_WIDTH_PX, VIEW_HEIGHT_PX);
    let (res, n) = counted(|| {
        for k in 0..4 {
            let pose = RenderPose {
                position_m: Point2::new(-0.3 * k as f64, 10.0 + 5.0 * k as f64),
                yaw_rad: FRAC_PI_2 + 0.05 * k as f64,
                light: Some(LightPhase::Green),
            };
            r.render(&pose, &mut views)?;
        }
        r.render_plant(&plant, &mut views)
    });
    res.unwrap();
    assert_eq!(n, 0, "allocations while rendering");
}
