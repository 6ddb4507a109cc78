//! The simulator camera on this machine's Vulkan adapter (lavapipe without a GPU): objects land
//! where the view puts them, nearer objects hide farther ones in the image and in the masks,
//! colours are shaded, frames are deterministic, a frame becomes a participant-page scene, and its
//! depth image, intrinsics and extrinsics put a pixel on the surface it shows.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // test code

use noir_server::camera::{Camera, CameraFrame, CameraScene, Item, Shape, View};
use noir_server::stimulus::scene::SceneStore;

const W: u32 = 640;
const H: u32 = 480;

fn item(shape: Shape, at: [f32; 3], color: [f32; 3], mask_id: u32) -> Item {
    Item {
        shape,
        translation_m: at,
        rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
        color_rgb: color,
        mask_id,
    }
}

fn scene() -> CameraScene {
    let table = item(
        Shape::Box {
            half_extents_m: [0.4, 0.6, 0.02],
        },
        [0.45, 0.0, 0.2],
        [0.55, 0.4, 0.25],
        0,
    );
    let red_box = item(
        Shape::Box {
            half_extents_m: [0.04, 0.04, 0.06],
        },
        [0.45, -0.15, 0.28],
        [0.8, 0.1, 0.1],
        1,
    );
    let blue_can = item(
        Shape::Cylinder {
            radius_m: 0.04,
            half_height_m: 0.06,
        },
        [0.45, 0.15, 0.28],
        [0.1, 0.2, 0.8],
        2,
    );
    // A small ball straight behind the red box on the camera's line of sight: hidden.
    let eye = View::default().eye_m;
    let dir: Vec<f32> = (0..3).map(|i| [0.45, -0.15, 0.28][i] - eye[i]).collect();
    let behind = [
        eye[0] + 1.25 * dir[0],
        eye[1] + 1.25 * dir[1],
        eye[2] + 1.25 * dir[2],
    ];
    let hidden_ball = item(Shape::Sphere { radius_m: 0.02 }, behind, [0.1, 0.8, 0.1], 3);
    CameraScene {
        view: View::default(),
        light_dir: [-0.3, 0.2, -1.0],
        ambient: 0.35,
        background_rgb: [0.9, 0.9, 0.9],
        items: vec![table, red_box, blue_can, hidden_ball],
    }
}

fn camera() -> Option<Camera> {
    match Camera::new(W, H) {
        Ok(c) => Some(c),
        Err(e) => {
            // scripts/setup installs lavapipe, so CI always has an adapter; say so if not.
            noir_testkit::skip(
                "the camera tests",
                &format!("no camera on this machine: {e}"),
            );
            None
        }
    }
}

fn centroid(frame: &CameraFrame, id: u32) -> (f64, f64) {
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
    for (i, &v) in frame.ids.iter().enumerate() {
        if v == id {
            sx += (i % W as usize) as f64;
            sy += (i / W as usize) as f64;
            n += 1.0;
        }
    }
    (sx / n, sy / n)
}

#[test]
fn objects_are_where_the_view_puts_them_and_occlude() {
    let Some(mut cam) = camera() else { return };
    eprintln!("camera adapter: {}", cam.adapter_name());
    let frame = cam.render(&scene()).unwrap();
    assert_eq!(frame.rgb.len(), (W * H * 3) as usize);
    let (a1, a2, a3) = (frame.area_px(1), frame.area_px(2), frame.area_px(3));
    eprintln!("mask areas: red box {a1} px, blue can {a2} px, hidden ball {a3} px");
    assert!(a1 > 300 && a2 > 300, "objects too small: {a1}, {a2}");
    assert_eq!(a3, 0, "the ball behind the box must be hidden");
    // The camera looks along −x with z up, so +y is to the right of the image.
    let (x1, y1) = centroid(&frame, 1);
    let (x2, y2) = centroid(&frame, 2);
    assert!(x1 < W as f64 / 2.0 && x2 > W as f64 / 2.0, "{x1} {x2}");
    assert!(
        (y1 - y2).abs() < 10.0,
        "same height on the table: {y1} {y2}"
    );
    // Shaded colours: the red box's pixels are red, the can's blue, the background as cleared.
    let px = |x: f64, y: f64| {
        let i = (y.round() as usize * W as usize + x.round() as usize) * 3;
        [frame.rgb[i], frame.rgb[i + 1], frame.rgb[i + 2]]
    };
    let [r, g, b] = px(x1, y1);
    assert!(r > 2 * g.max(b) && r > 60, "red box pixel {r} {g} {b}");
    let [r, g, b] = px(x2, y2);
    assert!(b > 2 * r.max(g) && b > 60, "blue can pixel {r} {g} {b}");
    assert_eq!(px(3.0, 3.0), [230, 230, 230], "background");
    assert_eq!(frame.ids[0], 0);
}

#[test]
fn frames_are_deterministic_and_become_a_page_scene() {
    let Some(mut cam) = camera() else { return };
    let a = cam.render(&scene()).unwrap();
    let b = cam.render(&scene()).unwrap();
    assert!(a == b, "two renders of one scene differ");
    let objects = vec![
        (1, "red_box_1".to_owned(), "box".to_owned()),
        (2, "blue_can_1".to_owned(), "can".to_owned()),
    ];
    let raw = a.to_raw_scene(&objects);
    let mut store = SceneStore::default();
    let info = store.insert(&raw, None).unwrap();
    assert_eq!(info.objects.len(), 2);
    assert_eq!(info.objects[0].mask.area_px(), a.area_px(1) as u64);
    // A bad item is refused with its index, not drawn.
    let mut bad = scene();
    bad.items[2].rotation_xyzw = [0.0; 4];
    let err = cam.render(&bad).unwrap_err().to_string();
    assert!(err.contains("item 2"), "{err}");
}

/// The depth image is metric and exact, and the view's intrinsics and extrinsics are those of
/// the image: back-projecting a pixel's depth lands on the surface the id buffer says is there.
#[test]
fn depth_with_intrinsics_and_extrinsics_gives_the_surface() {
    use noir_server::perception::geometry::{Intrinsics, pixel_to_base};
    let Some(mut cam) = camera() else { return };
    let scene = scene();
    let frame = cam.render(&scene).unwrap();
    let k: Intrinsics = scene.view.intrinsics(W, H);
    let camera_to_world = scene.view.camera_to_world().unwrap();
    let (w, h) = (W as usize, H as usize);
    assert!(frame.depth_m[0].is_nan(), "the background has no depth");
    // The red box's top is at z = 0.34 m: every pixel of it whose back-projection is that high.
    let mut n_top = 0;
    for (i, (&id, &z)) in frame.ids.iter().zip(&frame.depth_m).enumerate() {
        if id != 1 {
            continue;
        }
        assert!(z.is_finite() && z > 0.0);
        let p = camera_to_world * k.deproject((i % w) as f64, (i / w) as f64, f64::from(z));
        let on_box = (p.x - 0.45).abs() <= 0.0401 && (p.y + 0.15).abs() <= 0.0401;
        assert!(
            on_box && p.z > 0.219 && p.z < 0.3401,
            "{p} is not on the box"
        );
        if (p.z - 0.34).abs() < 0.002 {
            n_top += 1;
        }
    }
    eprintln!("red box top (within 2 mm of z = 0.34 m): {n_top} px");
    assert!(n_top > 100);
    // The intrinsics project as the view does (pixel centres at integers).
    let world = nalgebra::Point3::new(0.45, 0.15, 0.34);
    let [fx, fy] = scene
        .view
        .project(W as f32 / H as f32, [world.x, world.y, world.z])
        .unwrap();
    let [u, v] = k.project(&(camera_to_world.inverse() * world)).unwrap();
    assert!((u - (fx * W as f64 - 0.5)).abs() < 0.01, "{u} vs {fx}");
    assert!((v - (fy * H as f64 - 0.5)).abs() < 0.01, "{v} vs {fy}");
    // The can's top centre, through the depth image.
    let p = pixel_to_base(u, v, &frame.depth_m, w, h, &k, &camera_to_world, 2).unwrap();
    eprintln!("can top centre from depth: {p}");
    assert!((p - world).norm() < 0.002, "{p} vs {world}");
}
