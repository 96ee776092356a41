//! Unit tests of the plant's views in the binary.

use super::strip::{compose_strip, WAYPOINT_RGB};
use super::*;
use neat_models::bev::EgoPointM;
use neat_plant::can::NodeConfig;
use neat_plant::render::camera::{VIEW_HEIGHT_PX, VIEW_WIDTH_PX};
use neat_plant::CameraViews;
use neat_plant::{Plant, PlantConfig, Route, TrafficLight, VehicleParams};

fn node() -> Arc<Mutex<VehicleNode>> {
    let plant = Plant::new(
        VehicleParams::default(),
        PlantConfig::default(),
        Route::parse_spec("straight:30,right:20:90,straight:50").unwrap(),
        Some(TrafficLight::parse_spec("20@red:100").unwrap()),
    )
    .unwrap();
    Arc::new(Mutex::new(VehicleNode::new(
        plant,
        NodeConfig::default(),
        0,
    )))
}

fn views_of(renderer: &Renderer, pose: &RenderPose) -> CameraViews {
    let mut v = CameraViews::new(VIEW_WIDTH_PX, VIEW_HEIGHT_PX);
    renderer.render(pose, &mut v).unwrap();
    v
}

#[test]
fn the_frame_source_hands_perception_the_rendered_views() {
    let node = node();
    let renderer = Arc::new(Renderer::for_plant(node.lock().unwrap().plant()).unwrap());
    let last: LastPose = Arc::new(Mutex::new(None));
    let mut src = PlantFrameSource::new(node.clone(), renderer.clone(), last.clone());
    let mut frame = CameraFrame::blank(1, 1);
    for k in 0..2u64 {
        assert!(src.next_frame(&mut frame).unwrap());
        let n = node.lock().unwrap();
        let pose = RenderPose::of(n.plant());
        let want = views_of(&renderer, &pose);
        assert_eq!(frame.front.dimensions(), (VIEW_WIDTH_PX, VIEW_HEIGHT_PX));
        assert_eq!(frame.front.as_raw(), want.view(View::Front));
        assert_eq!(frame.left.as_raw(), want.view(View::Left));
        assert_eq!(frame.right.as_raw(), want.view(View::Right));
        assert_eq!(frame.index, k);
        let t = n.plant().route_target_ego_m();
        assert_eq!(frame.target_point_m, [t.x, t.y]);
        assert_eq!(last.lock().unwrap().unwrap().pose, pose);
        drop(n);
        // The vehicle moves on: the next frame shows the new pose.
        let mut n = node.lock().unwrap();
        let mut st = *n.plant().state();
        st.position_m.y += 3.0;
        n.plant_mut().set_state(st);
    }
}

#[test]
fn a_strip_is_the_three_views_with_the_vote_on_the_front() {
    let node = node();
    let renderer = Renderer::for_plant(node.lock().unwrap().plant()).unwrap();
    let pose = RenderPose::of(node.lock().unwrap().plant());
    let views = views_of(&renderer, &pose);
    let mut waypoints = Waypoints::new();
    for k in 1..=4 {
        waypoints.push([0.0, -3.0 * k as f32]).unwrap();
    }
    for (vote, rgb) in [
        (
            Vote::Ok {
                waypoints: waypoints.clone(),
                red_light: true,
            },
            [230, 20, 20],
        ),
        (
            Vote::Ok {
                waypoints: waypoints.clone(),
                red_light: false,
            },
            [20, 190, 60],
        ),
        (Vote::None, [128, 128, 128]),
    ] {
        let strip = compose_strip(&renderer, &views, &vote, "t 0.0 s").unwrap();
        assert_eq!(strip.dimensions(), (3 * VIEW_WIDTH_PX, VIEW_HEIGHT_PX));
        // Strip order: left | front | right.
        for (view, x0) in [(View::Left, 0), (View::Right, 2 * VIEW_WIDTH_PX)] {
            for v in (0..VIEW_HEIGHT_PX).step_by(7) {
                for u in (0..VIEW_WIDTH_PX).step_by(5) {
                    let i = ((v * VIEW_WIDTH_PX + u) * 3) as usize;
                    assert_eq!(
                        strip.get_pixel(x0 + u, v).0,
                        views.view(view)[i..i + 3],
                        "{view:?} ({u}, {v})"
                    );
                }
            }
        }
        let x0 = VIEW_WIDTH_PX;
        assert_eq!(strip.get_pixel(x0 + 18, 18).0, rgb, "{vote:?}");
        // The second waypoint, 6 m ahead of the rear axle on the ground,
        // is drawn where the front camera sees it.
        let p = renderer
            .project_ego(View::Front, EgoPointM::new(0.0, -3.0 * 2.0))
            .unwrap();
        let drawn = strip.get_pixel(x0 + p.x as u32, p.y as u32).0;
        let want = WAYPOINT_RGB;
        if matches!(vote, Vote::Ok { .. }) {
            assert_eq!(drawn, want);
        } else {
            assert_ne!(drawn, want);
        }
    }
}

/// Marks at the front view's edge are cut there: a waypoint whose dot
/// reaches past the front view's right edge leaves the right view as rendered.
#[test]
fn marks_stay_inside_the_front_view() {
    let node = node();
    let renderer = Renderer::for_plant(node.lock().unwrap().plant()).unwrap();
    let pose = RenderPose::of(node.lock().unwrap().plant());
    let views = views_of(&renderer, &pose);
    // A ground point ahead that the front camera sees within 2 px of its right edge.
    let edge = (-2000..2000)
        .map(|k| EgoPointM::new(k as f32 * 0.01, -6.0))
        .find(|&e| {
            renderer.project_ego(View::Front, e).is_some_and(|p| {
                p.x >= f64::from(VIEW_WIDTH_PX - 2) && p.x < f64::from(VIEW_WIDTH_PX)
            })
        })
        .expect("a ground point at the front view's right edge");
    let mut waypoints = Waypoints::new();
    waypoints.push([edge.x, edge.y]).unwrap();
    let vote = Vote::Ok {
        waypoints,
        red_light: false,
    };
    let strip = compose_strip(&renderer, &views, &vote, "t 0.0 s").unwrap();
    let x0 = 2 * VIEW_WIDTH_PX;
    for v in 0..VIEW_HEIGHT_PX {
        for u in 0..8 {
            let i = ((v * VIEW_WIDTH_PX + u) * 3) as usize;
            assert_eq!(
                strip.get_pixel(x0 + u, v).0,
                views.view(View::Right)[i..i + 3],
                "right view ({u}, {v})"
            );
        }
    }
}

#[test]
fn the_writer_writes_the_views_named_by_plant_time() {
    let node = node();
    let renderer = Arc::new(Renderer::for_plant(node.lock().unwrap().plant()).unwrap());
    let dir = tempfile::tempdir().unwrap();
    let scene = SceneSpec {
        route: "straight:30,right:20:90,straight:50".into(),
        light: None,
    };
    let w = ViewWriter::spawn(renderer.clone(), scene, dir.path()).unwrap();
    let pose = RenderPose::of(node.lock().unwrap().plant());
    let seen = SeenPose {
        time_ns: 2_500_000_000,
        pose,
    };
    assert!(w.submitter().submit(ViewJob { seen, vote: None }));
    let files = w.finish().unwrap();
    let want = views_of(&renderer, &pose);
    assert_eq!(files.len(), 3);
    for view in View::ALL {
        let name = view.name();
        let path = dir.path().join(format!("{name}-t00002.5s.png"));
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!(img.as_raw(), want.view(view), "{}", path.display());
    }
}
