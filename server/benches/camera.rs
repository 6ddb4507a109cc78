//! Camera frames per second at 640 × 480: a table top with the Panda-sized clutter of a NOIR
//! scene (a table and 12 objects), rendered and read back (image + mask ids), on this machine's
//! Vulkan adapter (lavapipe without a GPU; LP_NUM_THREADS=1 for "one core").

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)] // bench code

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use noir_server::camera::{Camera, CameraScene, Item, Shape, View};

fn scene() -> CameraScene {
    let mut items = vec![Item {
        shape: Shape::Box {
            half_extents_m: [0.4, 0.6, 0.02],
        },
        translation_m: [0.45, 0.0, 0.2],
        rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
        color_rgb: [0.55, 0.4, 0.25],
        mask_id: 0,
    }];
    for i in 0..12 {
        let (row, col) = ((i / 4) as f32, (i % 4) as f32);
        let shape = match i % 3 {
            0 => Shape::Box {
                half_extents_m: [0.03, 0.03, 0.04],
            },
            1 => Shape::Cylinder {
                radius_m: 0.03,
                half_height_m: 0.05,
            },
            _ => Shape::Sphere { radius_m: 0.035 },
        };
        items.push(Item {
            shape,
            translation_m: [0.25 + 0.15 * row, -0.3 + 0.2 * col, 0.27],
            rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
            color_rgb: [0.2 + 0.05 * i as f32, 0.3, 0.8 - 0.05 * i as f32],
            mask_id: i + 1,
        });
    }
    CameraScene {
        view: View::default(),
        light_dir: [-0.3, 0.2, -1.0],
        ambient: 0.35,
        background_rgb: [0.9, 0.9, 0.9],
        items,
    }
}

fn camera_fps(c: &mut Criterion) {
    let mut camera = match Camera::new(640, 480) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("SKIPPED camera bench: {e}");
            return;
        }
    };
    eprintln!("camera adapter: {}", camera.adapter_name());
    let scene = scene();
    c.bench_function("camera_frame_640x480_13_items", |b| {
        b.iter(|| black_box(camera.render(black_box(&scene)).unwrap()))
    });
}

criterion_group!(benches, camera_fps);
criterion_main!(benches);
