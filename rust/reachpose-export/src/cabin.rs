//! The vehicle interior the project ships (`scenes/vehicle_interior/cabin.glb`): a
//! left-hand-drive car cabin made of simple shapes, with named nodes for where a seated
//! driver sits and what the hands reach for.
//!
//! World frame: metres, y up, the car's forward +z, x to the driver's left (the model
//! frame's axes, so a driver placed at the `seat` node with no rotation faces forward).
//! The floor is y = 0.
//!
//! The `seat` node is frame 0 of a seated 50th-percentile driver: the lumbosacral joint,
//! 70 mm (0.04 of stature, the body model's hip-to-lumbosacral offset) straight above the
//! seat's H-point. Grip nodes are where the palm centre is when gripping, not inside the
//! part: on the steering-wheel rim they sit 35 mm from the rim's centre line, toward the
//! driver and outward (rim tube 15 mm, half a palm 20 mm).

use gltf_json as json;
use json::validation::Checked::Valid;
use nalgebra::{Rotation3, Vector3};
use reachpose::body::{BodyMesh, capsule_mesh};

use crate::ExportError;
use crate::gltf_writer::{Builder, asset};

/// Seat H-point in the cabin (the hip joint centre of a seated driver), 0.28 m above the
/// floor (a sedan's H30): the seated m50's heels 1 cm above the floor and the m95's 1 cm
/// into it, for a seat that does not move (at 0.30 m the m50's stood 3 cm above it).
pub const H_POINT: [f64; 3] = [0.0, 0.28, 0.0];
/// The cushion's top below the H-point: where the seated m50's thighs and pelvis end below
/// the hip (their capsules, 0.075 m), so that they rest on it, not 5.5 cm into it.
const CUSHION_TOP_BELOW_H_POINT: f64 = 0.075;
/// The backrest's face behind the H-point: where the trunk's back is (its capsules, 0.11 m
/// about the spine). Upright, as the body's trunk is in its neutral posture: reclined by 8
/// degrees, it stood 3 to 11 cm behind the driver's back.
const BACKREST_BEHIND_H_POINT: f64 = 0.11;
/// Lumbosacral joint above the H-point: 0.04 of the 1.756 m stature of m50.
pub const LUMBOSACRAL_ABOVE_H_POINT: f64 = 0.0702;
const WHEEL_CENTRE: [f64; 3] = [0.0, 0.74, 0.46];
const WHEEL_RADIUS: f64 = 0.19;
const RIM_TUBE: f64 = 0.015;
/// The wheel leans from vertical by this much, its top away from the driver (its face
/// looks up toward the driver's chest).
const WHEEL_TILT_DEG: f64 = 25.0;
const GRIP_OFFSET_TOWARD_DRIVER: f64 = 0.03;
const GRIP_OFFSET_OUTWARD: f64 = 0.018;

/// A small dark checker texture for the dashboard (8x8 PNG), so that scenes with
/// textures are exercised.
const DASHBOARD_PNG: [u8; 88] = [
    137, 80, 78, 71, 13, 10, 26, 10, 0, 0, 0, 13, 73, 72, 68, 82, 0, 0, 0, 8, 0, 0, 0, 8, 8, 2, 0,
    0, 0, 75, 109, 41, 220, 0, 0, 0, 31, 73, 68, 65, 84, 120, 218, 99, 208, 208, 208, 3, 34, 55,
    55, 63, 32, 66, 102, 51, 224, 148, 192, 20, 130, 176, 113, 75, 208, 193, 14, 0, 203, 248, 43,
    1, 246, 197, 220, 1, 0, 0, 0, 0, 73, 69, 78, 68, 174, 66, 96, 130,
];

/// The named grip points: where the palm centre is when the hand holds each control.
pub fn grip_points() -> Vec<(&'static str, [f64; 3])> {
    let mut points: Vec<(&'static str, [f64; 3])> = [
        ("wheel_9", 90.0),
        ("wheel_3", -90.0),
        ("wheel_10", 60.0),
        ("wheel_2", -60.0),
    ]
    .into_iter()
    .map(|(name, angle)| (name, wheel_grip(angle)))
    .collect();
    points.push(("gear_lever", [-0.30, 0.47, 0.28]));
    points.push(("radio", [-0.30, 0.74, 0.62]));
    points.push(("door_handle", [0.47, 0.66, 0.34]));
    points
}

/// The palm centre gripping the rim at `angle` degrees from the top, toward the driver's
/// left when positive (the 9 o'clock position is 90).
fn wheel_grip(angle: f64) -> [f64; 3] {
    let (axis_toward_driver, radial) = wheel_frame(angle);
    let centre = Vector3::from(WHEEL_CENTRE);
    let on_rim = centre + radial * WHEEL_RADIUS;
    (on_rim + radial * GRIP_OFFSET_OUTWARD + axis_toward_driver * GRIP_OFFSET_TOWARD_DRIVER).into()
}

/// The wheel's axis pointing at the driver and the radial direction at `angle`.
fn wheel_frame(angle: f64) -> (Vector3<f64>, Vector3<f64>) {
    let tilt = Rotation3::from_axis_angle(&Vector3::x_axis(), WHEEL_TILT_DEG.to_radians());
    let toward_driver = tilt * Vector3::new(0.0, 0.0, -1.0);
    let a = angle.to_radians();
    let radial = tilt * Vector3::new(a.sin(), a.cos(), 0.0);
    (toward_driver, radial)
}

/// The cabin as a .glb file.
pub fn cabin_glb() -> Result<Vec<u8>, ExportError> {
    let mut b = Builder::new();
    b.root.asset = asset(
        format!(
            "reachpose {} vehicle interior (reachpose_export::cabin)",
            env!("CARGO_PKG_VERSION")
        ),
        None,
    );
    let trim = b.material("interior_trim", [0.35, 0.36, 0.38, 1.0]);
    let seat_fabric = b.material("seat_fabric", [0.18, 0.22, 0.30, 1.0]);
    let black = b.material("black_plastic", [0.05, 0.05, 0.06, 1.0]);
    let roof_lining = b.material("roof_lining", [0.75, 0.74, 0.70, 1.0]);
    let dashboard = textured_material(&mut b);
    let grip = b.material("grip_marker", [0.95, 0.75, 0.10, 1.0]);

    let mut scene_nodes = Vec::new();
    let mut part = |b: &mut Builder, name: &str, mesh: BodyMesh, material, uv: bool| {
        let mesh_index = b.mesh(name, &mesh, None, material);
        if uv {
            add_box_uvs(b, mesh_index, &mesh);
        }
        let node = b.root.push(json::Node {
            name: Some(name.into()),
            mesh: Some(mesh_index),
            ..Default::default()
        });
        scene_nodes.push(node);
    };
    let [hx, hy, hz] = H_POINT;
    part(
        &mut b,
        "floor",
        cuboid([0.0, -0.01, 0.3], [1.6, 0.02, 2.2]),
        trim,
        false,
    );
    part(
        &mut b,
        "roof",
        cuboid([0.0, 1.30, 0.2], [1.6, 0.03, 1.9]),
        roof_lining,
        false,
    );
    let cushion_top = hy - CUSHION_TOP_BELOW_H_POINT;
    part(
        &mut b,
        "seat_cushion",
        cuboid([hx, cushion_top - 0.06, hz + 0.12], [0.50, 0.12, 0.52]),
        seat_fabric,
        false,
    );
    part(
        &mut b,
        "seat_back",
        cuboid(
            [hx, cushion_top + 0.33, hz - BACKREST_BEHIND_H_POINT - 0.05],
            [0.50, 0.66, 0.10],
        ),
        seat_fabric,
        false,
    );
    part(
        &mut b,
        "dashboard",
        cuboid([0.0, 0.72, 0.86], [1.5, 0.26, 0.40]),
        dashboard,
        true,
    );
    part(
        &mut b,
        "centre_console",
        cuboid([-0.36, 0.22, 0.30], [0.22, 0.44, 0.90]),
        trim,
        false,
    );
    part(
        &mut b,
        "centre_stack",
        cuboid([-0.36, 0.62, 0.72], [0.24, 0.36, 0.16]),
        black,
        false,
    );
    part(
        &mut b,
        "door_panel",
        cuboid([0.56, 0.55, 0.25], [0.06, 0.70, 1.30]),
        trim,
        false,
    );
    part(&mut b, "steering_wheel", wheel(), black, false);
    let column_end = Vector3::from(WHEEL_CENTRE) - wheel_frame(0.0).0 * 0.30;
    part(
        &mut b,
        "steering_column",
        capsule_mesh(WHEEL_CENTRE, column_end.into(), 0.03),
        black,
        false,
    );
    let points = grip_points();
    let grip_point = |name: &str| {
        points
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, p)| *p)
            .expect("a grip point")
    };
    let knob = grip_point("gear_lever");
    part(
        &mut b,
        "gear_stick",
        capsule_mesh(
            [knob[0], 0.44, knob[2] - 0.02],
            [knob[0], knob[1] - 0.03, knob[2]],
            0.012,
        ),
        black,
        false,
    );
    part(
        &mut b,
        "gear_knob",
        capsule_mesh(
            [knob[0], knob[1] - 0.02, knob[2]],
            [knob[0], knob[1] - 0.02, knob[2]],
            0.028,
        ),
        black,
        false,
    );

    // Named placement and grip nodes (empty nodes: a viewer shows the shapes above).
    let seat = [hx, hy + LUMBOSACRAL_ABOVE_H_POINT, hz];
    scene_nodes.push(b.root.push(json::Node {
        name: Some("seat".into()),
        translation: Some(seat.map(|v| v as f32)),
        ..Default::default()
    }));
    let marker = capsule_mesh([0.0; 3], [0.0; 3], 0.008);
    let marker_mesh = b.mesh("grip_marker", &marker, None, grip);
    for (name, position) in points.iter().copied().chain([
        ("target_right_hand", grip_point("wheel_3")),
        ("target_left_hand", grip_point("wheel_9")),
    ]) {
        let is_grip = !name.starts_with("target_");
        scene_nodes.push(b.root.push(json::Node {
            name: Some(name.into()),
            translation: Some(position.map(|v| v as f32)),
            mesh: is_grip.then_some(marker_mesh),
            ..Default::default()
        }));
    }
    b.push_default_scene(Some("vehicle_interior"), scene_nodes);
    b.finish()
}

fn textured_material(b: &mut Builder) -> json::Index<json::Material> {
    let view = b.view(&DASHBOARD_PNG, None);
    let image = b.root.push(json::Image {
        buffer_view: Some(view),
        mime_type: Some(json::image::MimeType("image/png".into())),
        name: Some("dashboard_texture".into()),
        uri: None,
        extensions: None,
        extras: None,
    });
    let sampler = b.root.push(json::texture::Sampler {
        mag_filter: Some(Valid(json::texture::MagFilter::Nearest)),
        min_filter: Some(Valid(json::texture::MinFilter::Nearest)),
        ..Default::default()
    });
    let texture = b.root.push(json::Texture {
        name: Some("dashboard".into()),
        sampler: Some(sampler),
        source: image,
        extensions: None,
        extras: None,
    });
    b.root.push(json::Material {
        name: Some("dashboard".into()),
        pbr_metallic_roughness: json::material::PbrMetallicRoughness {
            base_color_texture: Some(json::texture::Info {
                index: texture,
                tex_coord: 0,
                extensions: None,
                extras: None,
            }),
            metallic_factor: json::material::StrengthFactor(0.0),
            roughness_factor: json::material::StrengthFactor(0.8),
            ..Default::default()
        },
        ..Default::default()
    })
}

/// Texture coordinates for a cuboid: each face's corners map to the unit square.
fn add_box_uvs(b: &mut Builder, mesh: json::Index<json::Mesh>, data: &BodyMesh) {
    let uvs: Vec<f32> = (0..data.positions.len())
        .flat_map(|v| match v % 4 {
            0 => [0.0, 0.0],
            1 => [1.0, 0.0],
            2 => [1.0, 1.0],
            _ => [0.0, 1.0],
        })
        .collect();
    let accessor = b.floats(&uvs, 2, Some(json::buffer::Target::ArrayBuffer), false);
    b.root.meshes[mesh.value()].primitives[0]
        .attributes
        .insert(Valid(json::mesh::Semantic::TexCoords(0)), accessor);
}

/// An axis-aligned box of `size` centred at `centre`: four vertices per face so that
/// each face has its own normal.
fn cuboid(centre: [f64; 3], size: [f64; 3]) -> BodyMesh {
    let c = Vector3::from(centre);
    let h = Vector3::from(size) / 2.0;
    let mut mesh = BodyMesh::default();
    for axis in 0..3 {
        for sign in [1.0, -1.0] {
            let mut normal = Vector3::zeros();
            normal[axis] = sign;
            let u_axis = (axis + 1) % 3;
            let v_axis = (axis + 2) % 3;
            let mut u = Vector3::zeros();
            u[u_axis] = h[u_axis];
            let mut v = Vector3::zeros();
            v[v_axis] = h[v_axis] * sign;
            let face = c + normal.component_mul(&h);
            let first = mesh.positions.len() as u32;
            for corner in [face - u - v, face + u - v, face + u + v, face - u + v] {
                mesh.positions.push(corner.into());
                mesh.normals.push(normal.into());
                mesh.vertex_frames.push(None);
            }
            mesh.triangles.push([first, first + 1, first + 2]);
            mesh.triangles.push([first, first + 2, first + 3]);
        }
    }
    mesh
}

/// The steering wheel's rim: a torus around the wheel axis.
fn wheel() -> BodyMesh {
    const AROUND: usize = 48;
    const TUBE: usize = 10;
    let centre = Vector3::from(WHEEL_CENTRE);
    let (axis, _) = wheel_frame(0.0);
    let mut mesh = BodyMesh::default();
    for i in 0..AROUND {
        let angle = 360.0 * i as f64 / AROUND as f64;
        let (_, radial) = wheel_frame(angle);
        for j in 0..TUBE {
            let phi = std::f64::consts::TAU * j as f64 / TUBE as f64;
            let normal = radial * phi.cos() + axis * phi.sin();
            mesh.positions
                .push((centre + radial * WHEEL_RADIUS + normal * RIM_TUBE).into());
            mesh.normals.push(normal.into());
            mesh.vertex_frames.push(None);
        }
    }
    let index = |i: usize, j: usize| ((i % AROUND) * TUBE + j % TUBE) as u32;
    for i in 0..AROUND {
        for j in 0..TUBE {
            let (a, b, c, d) = (
                index(i, j),
                index(i + 1, j),
                index(i + 1, j + 1),
                index(i, j + 1),
            );
            mesh.triangles.push([a, b, c]);
            mesh.triangles.push([a, c, d]);
        }
    }
    mesh
}
