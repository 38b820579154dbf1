//! glTF 2.0 binary (.glb) of a posed, skinned human, written with `gltf-json`.
//!
//! Layout: a human root node (placed where frame 0 sits in the world) carrying the joint
//! hierarchy; the skinned body mesh node at the scene root (the validator warns when a
//! skinned mesh has a transformed parent); small sphere markers at the targets. One
//! posture is held in the joint nodes' own transforms; several become an animation,
//! posture k at k/24 s.

use gltf_json as json;
use json::validation::Checked::Valid;
use json::validation::USize64;
use nalgebra::IsometryMatrix3;
use reachpose::body::{BodyMesh, body_mesh};

use crate::skeleton::{Skeleton, translation_rotation};
use crate::{ExportError, FPS, HumanExport};

/// The binary buffer being assembled and the root it belongs to.
pub(crate) struct Builder {
    pub(crate) root: json::Root,
    /// The binary chunk: data goes in only through `view`, which aligns it.
    bin: Vec<u8>,
    /// The buffer all new views go to.
    buffer: json::Index<json::Buffer>,
}

impl Builder {
    pub(crate) fn new() -> Builder {
        let mut root = json::Root::default();
        let buffer = push_empty_buffer(&mut root);
        Builder {
            root,
            bin: Vec::new(),
            buffer,
        }
    }

    /// Continues an existing document whose buffer 0 is the GLB binary chunk `bin`.
    pub(crate) fn extend(root: json::Root, bin: Vec<u8>) -> Builder {
        let mut builder = Builder {
            root,
            bin,
            buffer: json::Index::new(0),
        };
        if builder.root.buffers.is_empty() {
            builder.buffer = push_empty_buffer(&mut builder.root);
        }
        builder
    }

    /// Pads the binary chunk to a multiple of 4 bytes, as views of f32 and u32 data and
    /// the GLB chunk itself must be aligned.
    fn align_bin(&mut self) {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
    }

    pub(crate) fn view(
        &mut self,
        bytes: &[u8],
        target: Option<json::buffer::Target>,
    ) -> json::Index<json::buffer::View> {
        self.align_bin();
        let offset = self.bin.len();
        self.bin.extend_from_slice(bytes);
        self.root.push(json::buffer::View {
            buffer: self.buffer,
            byte_length: USize64(bytes.len() as u64),
            byte_offset: Some(USize64(offset as u64)),
            byte_stride: None,
            name: None,
            target: target.map(Valid),
            extensions: None,
            extras: None,
        })
    }

    /// An accessor over f32 elements of `width` components (VEC3, VEC4, MAT4, SCALAR).
    pub(crate) fn floats(
        &mut self,
        values: &[f32],
        width: usize,
        target: Option<json::buffer::Target>,
        with_bounds: bool,
    ) -> json::Index<json::Accessor> {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = self.view(&bytes, target);
        let (min, max) = if with_bounds {
            let mut min = vec![f32::INFINITY; width];
            let mut max = vec![f32::NEG_INFINITY; width];
            for chunk in values.chunks(width) {
                for c in 0..width {
                    min[c] = min[c].min(chunk[c]);
                    max[c] = max[c].max(chunk[c]);
                }
            }
            (Some(serde_json::json!(min)), Some(serde_json::json!(max)))
        } else {
            (None, None)
        };
        self.root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64((values.len() / width) as u64),
            component_type: Valid(json::accessor::GenericComponentType(
                json::accessor::ComponentType::F32,
            )),
            extensions: None,
            extras: None,
            type_: Valid(accessor_type(width)),
            min,
            max,
            name: None,
            normalized: false,
            sparse: None,
        })
    }

    fn integers(
        &mut self,
        bytes: Vec<u8>,
        count: usize,
        component: json::accessor::ComponentType,
        type_: json::accessor::Type,
        target: Option<json::buffer::Target>,
    ) -> json::Index<json::Accessor> {
        let view = self.view(&bytes, target);
        self.root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64(count as u64),
            component_type: Valid(json::accessor::GenericComponentType(component)),
            extensions: None,
            extras: None,
            type_: Valid(type_),
            min: None,
            max: None,
            name: None,
            normalized: false,
            sparse: None,
        })
    }

    pub(crate) fn material(&mut self, name: &str, color: [f32; 4]) -> json::Index<json::Material> {
        self.root.push(json::Material {
            name: Some(name.into()),
            pbr_metallic_roughness: json::material::PbrMetallicRoughness {
                base_color_factor: json::material::PbrBaseColorFactor(color),
                metallic_factor: json::material::StrengthFactor(0.0),
                roughness_factor: json::material::StrengthFactor(0.7),
                ..Default::default()
            },
            ..Default::default()
        })
    }

    /// A mesh of one primitive from positions, normals, triangles and optional skinning.
    pub(crate) fn mesh(
        &mut self,
        name: &str,
        mesh: &BodyMesh,
        skin_joints: Option<&[usize]>,
        material: json::Index<json::Material>,
    ) -> json::Index<json::Mesh> {
        let positions: Vec<f32> = mesh.positions.iter().flatten().map(|&v| v as f32).collect();
        let normals: Vec<f32> = mesh.normals.iter().flatten().map(|&v| v as f32).collect();
        let array = Some(json::buffer::Target::ArrayBuffer);
        let mut attributes = std::collections::BTreeMap::new();
        let p = self.floats(&positions, 3, array, true);
        attributes.insert(Valid(json::mesh::Semantic::Positions), p);
        let n = self.floats(&normals, 3, array, false);
        attributes.insert(Valid(json::mesh::Semantic::Normals), n);
        if let Some(joints) = skin_joints {
            let bytes: Vec<u8> = joints
                .iter()
                // Fits: check_names refuses models of more joints.
                .flat_map(|&j| [j as u16, 0, 0, 0])
                .flat_map(|v| v.to_le_bytes())
                .collect();
            let j = self.integers(
                bytes,
                joints.len(),
                json::accessor::ComponentType::U16,
                json::accessor::Type::Vec4,
                array,
            );
            attributes.insert(Valid(json::mesh::Semantic::Joints(0)), j);
            let weights: Vec<f32> = joints.iter().flat_map(|_| [1.0, 0.0, 0.0, 0.0]).collect();
            let w = self.floats(&weights, 4, array, false);
            attributes.insert(Valid(json::mesh::Semantic::Weights(0)), w);
        }
        let indices: Vec<u8> = mesh
            .triangles
            .iter()
            .flatten()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let i = self.integers(
            indices,
            mesh.triangles.len() * 3,
            json::accessor::ComponentType::U32,
            json::accessor::Type::Scalar,
            Some(json::buffer::Target::ElementArrayBuffer),
        );
        self.root.push(json::Mesh {
            extensions: None,
            extras: None,
            name: Some(name.into()),
            primitives: vec![json::mesh::Primitive {
                attributes,
                extensions: None,
                extras: None,
                indices: Some(i),
                material: Some(material),
                mode: Valid(json::mesh::Mode::Triangles),
                targets: None,
            }],
            weights: None,
        })
    }

    /// A node named `name` at `transform` (relative to its parent).
    fn node(&mut self, name: &str, transform: &IsometryMatrix3<f64>) -> json::Index<json::Node> {
        let (translation, rotation) = translation_rotation(transform);
        self.root.push(json::Node {
            name: Some(name.into()),
            translation: Some(translation),
            rotation: Some(json::scene::UnitQuaternion(rotation)),
            ..Default::default()
        })
    }

    fn add_child(&mut self, parent: json::Index<json::Node>, child: json::Index<json::Node>) {
        let node = &mut self.root.nodes[parent.value()];
        node.children.get_or_insert_with(Vec::new).push(child);
    }

    /// Adds a scene of `nodes` and makes it the one viewers show.
    pub(crate) fn push_default_scene(
        &mut self,
        name: Option<&str>,
        nodes: Vec<json::Index<json::Node>>,
    ) -> json::Index<json::Scene> {
        let scene = self.root.push(json::Scene {
            extensions: None,
            extras: None,
            name: name.map(Into::into),
            nodes,
        });
        self.root.scene = Some(scene);
        scene
    }

    /// The GLB file.
    pub(crate) fn finish(mut self) -> Result<Vec<u8>, ExportError> {
        self.align_bin();
        self.root.buffers[self.buffer.value()].byte_length = USize64(self.bin.len() as u64);
        let json = self
            .root
            .to_vec()
            .map_err(|e| ExportError::Internal(e.to_string()))?;
        let glb = gltf::binary::Glb {
            header: gltf::binary::Header {
                magic: *b"glTF",
                version: 2,
                length: 0, // to_vec computes it
            },
            json: std::borrow::Cow::Owned(json),
            bin: Some(std::borrow::Cow::Owned(self.bin)),
        };
        glb.to_vec()
            .map_err(|e| ExportError::Internal(e.to_string()))
    }
}

/// `rgb` with alpha 1.
fn opaque([r, g, b]: [f32; 3]) -> [f32; 4] {
    [r, g, b, 1.0]
}

/// The `asset` of a glTF 2.0 document written by `generator`.
pub(crate) fn asset(generator: String, extras: json::Extras) -> json::Asset {
    json::Asset {
        copyright: None,
        extensions: None,
        extras,
        generator: Some(generator),
        min_version: None,
        version: "2.0".into(),
    }
}

/// A buffer without data yet (its length is set when the GLB is finished).
fn push_empty_buffer(root: &mut json::Root) -> json::Index<json::Buffer> {
    root.push(json::Buffer {
        byte_length: USize64(0),
        name: None,
        uri: None,
        extensions: None,
        extras: None,
    })
}

fn accessor_type(width: usize) -> json::accessor::Type {
    match width {
        1 => json::accessor::Type::Scalar,
        2 => json::accessor::Type::Vec2,
        3 => json::accessor::Type::Vec3,
        4 => json::accessor::Type::Vec4,
        16 => json::accessor::Type::Mat4,
        _ => unreachable!("no accessor type of width {width}"),
    }
}

/// The nodes a human added to a document: the scene-root nodes to list in a scene.
pub(crate) struct AddedHuman {
    pub scene_nodes: Vec<json::Index<json::Node>>,
}

/// Adds the human of `export` to the document: skeleton nodes under a root placed at
/// `export.placement`, the skinned body mesh, target markers and, for several postures,
/// an animation.
pub(crate) fn add_human(builder: &mut Builder, export: &HumanExport) -> AddedHuman {
    let skeleton = Skeleton::new(export.model, export.postures);
    let joints = add_joint_nodes(builder, export, &skeleton);
    let body = add_skinned_body(builder, export, &skeleton, &joints);
    let markers = if export.targets.is_empty() {
        Vec::new()
    } else {
        add_markers(builder, export, joints[0])
    };
    if export.postures.len() > 1 {
        add_animation(builder, export, &skeleton, &joints, &markers);
    }
    AddedHuman {
        scene_nodes: vec![joints[0], body],
    }
}

/// One node per joint holding the first posture, parents before children (the skeleton
/// is in that order); the root, placed at `export.placement`, carries the provenance too
/// (in a scene posed into, the asset is the scene's).
fn add_joint_nodes(
    builder: &mut Builder,
    export: &HumanExport,
    skeleton: &Skeleton,
) -> Vec<json::Index<json::Node>> {
    let first = &skeleton.local[0];
    let mut nodes = Vec::with_capacity(skeleton.joints.len());
    for (j, joint) in skeleton.joints.iter().enumerate() {
        let node = match joint.parent {
            Some(p) => {
                let node = builder.node(&joint.name, &first[j]);
                builder.add_child(nodes[p], node);
                node
            }
            // The root is no frame's: in a scene with a human already, it takes a free name.
            None => {
                let name = unused_node_name(&builder.root, &joint.name);
                builder.node(&name, &export.placement)
            }
        };
        nodes.push(node);
    }
    builder.root.nodes[nodes[0].value()].extras = crate::provenance_extras(export);
    nodes
}

/// The body mesh skinned to `joints`, its node at the scene root.
fn add_skinned_body(
    builder: &mut Builder,
    export: &HumanExport,
    skeleton: &Skeleton,
    joints: &[json::Index<json::Node>],
) -> json::Index<json::Node> {
    let model = export.model;
    // Inverse bind matrices of the neutral posture in the model frame (the mesh's space);
    // the root's placement applies to mesh and joints alike.
    let mut inverse_bind = Vec::with_capacity(16 * joints.len());
    for bind in &skeleton.bind {
        let m = bind.inverse().to_homogeneous();
        inverse_bind.extend(m.as_slice().iter().map(|&v| v as f32)); // column-major
    }
    let ibm = builder.floats(&inverse_bind, 16, None, false);
    let skin = builder.root.push(json::Skin {
        extensions: None,
        extras: None,
        inverse_bind_matrices: Some(ibm),
        joints: joints.to_vec(),
        name: Some(format!("{}_skin", crate::model_identifier(model))),
        skeleton: Some(joints[0]),
    });

    let body = body_mesh(model, export.body_posture);
    let vertex_joints: Vec<usize> = body
        .vertex_frames
        .iter()
        .map(|f| Skeleton::vertex_joint(*f))
        .collect();
    let skin_material = builder.material("skin", opaque(crate::SKIN_COLOR));
    let body_mesh_index = builder.mesh("body", &body, Some(&vertex_joints), skin_material);
    builder.root.push(json::Node {
        name: Some(unused_node_name(
            &builder.root,
            &crate::body_node_name(model),
        )),
        mesh: Some(body_mesh_index),
        skin: Some(skin),
        ..Default::default()
    })
}

/// The target markers of the first posture: small spheres, children of the human `root`
/// so they share frame 0. Each with its effector, for the animation.
fn add_markers(
    builder: &mut Builder,
    export: &HumanExport,
    root: json::Index<json::Node>,
) -> Vec<(usize, json::Index<json::Node>)> {
    let marker_material = builder.material("target", opaque(crate::MARKER_COLOR));
    let sphere = crate::marker_sphere();
    let sphere_mesh = builder.mesh("target_marker", &sphere, None, marker_material);
    let mut markers = Vec::new();
    for e in export.marked_effectors() {
        let position = export.marker_positions(e)[0];
        // A scene the human is posed into may name its own target nodes so
        // (`pose-scene`'s defaults): the marker then takes another name.
        let mut name = crate::marker_name(&export.model.effectors()[e].name);
        if has_node_named(&builder.root, &name) {
            name = unused_node_name(&builder.root, &format!("reachpose_{name}"));
        }
        let node = builder.root.push(json::Node {
            name: Some(name),
            mesh: Some(sphere_mesh),
            translation: Some(position.map(|v| v as f32)),
            // Hidden where the first posture leaves that hand free (as the animation does).
            scale: (!export.is_marked(0, e)).then_some([0.0; 3]),
            ..Default::default()
        });
        builder.add_child(root, node);
        markers.push((e, node));
    }
    markers
}

fn has_node_named(root: &json::Root, name: &str) -> bool {
    root.nodes.iter().any(|n| n.name.as_deref() == Some(name))
}

/// `name`, or the first of `name_2`, `name_3`, ... that no node of the document has yet.
fn unused_node_name(root: &json::Root, name: &str) -> String {
    if !has_node_named(root, name) {
        return name.to_string();
    }
    (2..)
        .map(|k| format!("{name}_{k}"))
        .find(|candidate| !has_node_named(root, candidate))
        .expect("some suffix is free")
}

/// Posture k's key time: the largest single-precision value not after k/24 s, so that a
/// reader sampling at k/24 s in double precision is on or past the key. Rounded to the
/// nearest, a third of the keys lay just after their time (2/24 s was stored as
/// 0.083333336), and three.js, sampling at 2/24, showed row 1's marker (a STEP channel).
pub(crate) fn key_time(k: usize) -> f32 {
    let exact = k as f64 / f64::from(FPS);
    let stored = exact as f32;
    if f64::from(stored) > exact {
        stored.next_down()
    } else {
        stored
    }
}

fn add_animation(
    builder: &mut Builder,
    export: &HumanExport,
    skeleton: &Skeleton,
    nodes: &[json::Index<json::Node>],
    markers: &[(usize, json::Index<json::Node>)],
) {
    let count = export.postures.len();
    let times: Vec<f32> = (0..count).map(key_time).collect();
    let input = builder.floats(&times, 1, None, true);
    let mut channels = Vec::new();
    let mut samplers = Vec::new();
    let mut push_channel = |builder: &mut Builder,
                            node: json::Index<json::Node>,
                            path: json::animation::Property,
                            values: Vec<f32>,
                            width: usize| {
        // A marker shown or hidden switches at its row; everything else moves between rows.
        let interpolation = if path == json::animation::Property::Scale {
            json::animation::Interpolation::Step
        } else {
            json::animation::Interpolation::Linear
        };
        let output = builder.floats(&values, width, None, false);
        samplers.push(json::animation::Sampler {
            extensions: None,
            extras: None,
            input,
            interpolation: Valid(interpolation),
            output,
        });
        channels.push(json::animation::Channel {
            sampler: json::Index::new(samplers.len() as u32 - 1),
            target: json::animation::Target {
                extensions: None,
                extras: None,
                node,
                path: Valid(path),
            },
            extensions: None,
            extras: None,
        });
    };
    let local_rotations = skeleton.local_rotations();
    for (j, joint) in skeleton.joints.iter().enumerate() {
        if joint.parent.is_none() {
            continue; // the root stays where it is placed
        }
        let mut translations = Vec::with_capacity(3 * count);
        let mut rotations = Vec::with_capacity(4 * count);
        for (local, local_rotation) in skeleton.local.iter().zip(&local_rotations) {
            let t = local[j].translation.vector;
            let r = local_rotation[j];
            translations.extend([t.x, t.y, t.z].map(|v| v as f32));
            rotations.extend([r.i, r.j, r.k, r.w].map(|v| v as f32));
        }
        push_channel(
            builder,
            nodes[j],
            json::animation::Property::Translation,
            translations,
            3,
        );
        push_channel(
            builder,
            nodes[j],
            json::animation::Property::Rotation,
            rotations,
            4,
        );
    }
    for (e, node) in markers {
        let mut translations = Vec::with_capacity(3 * count);
        for position in export.marker_positions(*e) {
            translations.extend(position.map(|v| v as f32));
        }
        push_channel(
            builder,
            *node,
            json::animation::Property::Translation,
            translations,
            3,
        );
        if (0..count).any(|k| !export.is_marked(k, *e)) {
            // Hidden (scale 0) in the rows where that hand is free: no target shown there.
            let scales = (0..count)
                .flat_map(|k| [if export.is_marked(k, *e) { 1.0 } else { 0.0 }; 3])
                .collect();
            push_channel(builder, *node, json::animation::Property::Scale, scales, 3);
        }
    }
    builder.root.push(json::Animation {
        extensions: None,
        extras: None,
        channels,
        name: Some("postures".into()),
        samplers,
    });
}
