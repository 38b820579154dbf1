//! Posing a human into an existing glTF binary scene: read the scene with `gltf-json`,
//! find named nodes' world transforms, and write the scene back with the human added.
//! Everything in the input (nodes, meshes, materials, textures, extensions, the binary
//! chunk) is kept, and a scene with JSON gltf-json cannot keep is refused; the human's
//! data is appended.

use gltf_json as json;
use nalgebra::{IsometryMatrix3, Matrix3, Matrix4, Rotation3, Translation3};

use crate::gltf_writer::{Builder, add_human};
use crate::{ExportError, HumanExport};

/// A glTF binary scene read into memory.
#[derive(Debug, Clone)]
pub struct Scene {
    root: json::Root,
    bin: Vec<u8>,
    /// Per node: its parent node, if any.
    parents: Vec<Option<usize>>,
}

impl Scene {
    /// Reads a .glb (self-contained: buffer 0 is its binary chunk).
    /// Refused when the typed document would drop any of its JSON (see `first_dropped`).
    pub fn from_glb(bytes: &[u8]) -> Result<Scene, ExportError> {
        let unreadable = |e: &dyn std::fmt::Display| ExportError::Scene(e.to_string());
        let (json_chunk, blob) = if bytes.starts_with(b"glTF") {
            let glb = gltf::binary::Glb::from_slice(bytes).map_err(|e| unreadable(&e))?;
            (glb.json.into_owned(), glb.bin.map(|b| b.into_owned()))
        } else {
            (bytes.to_vec(), None)
        };
        let input: serde_json::Value =
            serde_json::from_slice(&json_chunk).map_err(|e| unreadable(&e))?;
        check_animation_targets(&input)?;
        let root = json::Root::from_slice(&json_chunk).map_err(|e| unreadable(&e))?;
        check_valid(&root)?;
        check_nothing_dropped(&input, &root)?;
        check_self_contained(&root)?;
        let bin = blob.unwrap_or_default();
        check_binary_chunk(&root, &bin)?;
        let parents = node_parents(&root)?;
        Ok(Scene { root, bin, parents })
    }

    /// The names of the scene's nodes, in node order (unnamed nodes are skipped).
    pub fn node_names(&self) -> Vec<&str> {
        self.root
            .nodes
            .iter()
            .filter_map(|n| n.name.as_deref())
            .collect()
    }

    /// The placement of the node named `name` (see `node_named`): its world position and orientation,
    /// any scale of it or its parents taken out (a scene modelled in millimetres still
    /// seats a human of its own size). A sheared or mirrored node places nothing.
    pub fn node_world(&self, name: &str) -> Result<IsometryMatrix3<f64>, ExportError> {
        placement(&self.world_matrix(name)?).ok_or_else(|| ExportError::NotRigid {
            node: name.to_string(),
        })
    }

    /// The world position of the node named `name` (see `node_named`; its origin, under
    /// any transform).
    pub fn node_world_position(&self, name: &str) -> Result<[f64; 3], ExportError> {
        let world = self.world_matrix(name)?;
        Ok([world[(0, 3)], world[(1, 3)], world[(2, 3)]])
    }

    fn world_matrix(&self, name: &str) -> Result<Matrix4<f64>, ExportError> {
        let index = self.node_named(name)?;
        let mut world = Matrix4::identity();
        let mut cursor = Some(index);
        while let Some(i) = cursor {
            let node = &self.root.nodes[i];
            let local = local_matrix(node).ok_or_else(|| ExportError::NoRotation {
                node: match node.name.as_deref() {
                    Some(name) => format!("{name:?}"),
                    None => format!("{i} (unnamed)"),
                },
                rotation: node.rotation.map_or([0.0; 4], |r| r.0),
            })?;
            world = local * world;
            cursor = self.parents[i];
        }
        Ok(world)
    }

    /// The one node named `name` in the scene the human is posed into (the file's default
    /// scene; every node when it has no scenes): a node of another scene is not there, and
    /// a name two nodes share places nothing.
    fn node_named(&self, name: &str) -> Result<usize, ExportError> {
        let in_scene = self.nodes_in_posed_scene();
        let named: Vec<usize> = (0..self.root.nodes.len())
            .filter(|&i| self.root.nodes[i].name.as_deref() == Some(name))
            .collect();
        let here: Vec<usize> = named.iter().copied().filter(|&i| in_scene[i]).collect();
        match here.as_slice() {
            [index] => Ok(*index),
            [] if !named.is_empty() => Err(ExportError::NodeLookup(format!(
                "node {name:?} is not in the scene the human is posed into{}",
                self.posed_scene()
                    .map_or(String::new(), |s| format!(" (scene {s})"))
            ))),
            [] => Err(ExportError::MissingNode(name.to_string())),
            _ => Err(ExportError::NodeLookup(format!(
                "{} nodes are named {name:?}; the node to seat or reach for needs a name of its own",
                here.len()
            ))),
        }
    }

    /// The scene the human is added to (`with_human`): the default one, else the first;
    /// None when the file has no scenes.
    fn posed_scene(&self) -> Option<usize> {
        let root = &self.root;
        match root.scene {
            Some(scene) => Some(scene.value()),
            None if !root.scenes.is_empty() => Some(0),
            None => None,
        }
    }

    /// Per node: whether it is in the scene the human is added to (every node when the
    /// file has no scenes).
    fn nodes_in_posed_scene(&self) -> Vec<bool> {
        let root = &self.root;
        let Some(scene) = self.posed_scene().and_then(|s| root.scenes.get(s)) else {
            return vec![true; root.nodes.len()];
        };
        let mut in_scene = vec![false; root.nodes.len()];
        let mut stack: Vec<usize> = scene.nodes.iter().map(|n| n.value()).collect();
        while let Some(i) = stack.pop() {
            if i < in_scene.len() && !in_scene[i] {
                in_scene[i] = true;
                stack.extend(root.nodes[i].children.iter().flatten().map(|c| c.value()));
            }
        }
        in_scene
    }

    /// Refuses a scene that already has a node named like a joint of a human of `model`
    /// (a frame, an `<effector>_end`): that joint could not be found by name. (Its root,
    /// body and markers take other names in such a scene.)
    pub fn check_human_names(&self, model: &reachpose::Model) -> Result<(), ExportError> {
        let taken = self.node_names();
        match crate::joint_names(model)
            .into_iter()
            .find(|(name, _)| taken.contains(&name.as_str()))
        {
            Some((name, what)) => Err(ExportError::SceneNameClash { name, what }),
            None => Ok(()),
        }
    }

    /// The scene with `export`'s human added to its default scene, as a .glb.
    pub fn with_human(self, export: &HumanExport) -> Result<Vec<u8>, ExportError> {
        export.validate()?;
        self.check_human_names(export.model)?;
        // A file without scenes shows nothing of its own in a viewer once the human's
        // scene is added, unless that scene lists its nodes too.
        let parentless: Vec<json::Index<json::Node>> = (0..self.parents.len())
            .filter(|&i| self.parents[i].is_none())
            .map(|i| json::Index::new(i as u32))
            .collect();
        let mut builder = Builder::extend(self.root, self.bin);
        let added = add_human(&mut builder, export);
        let scene = match builder.root.scene {
            Some(scene) => scene.value(),
            None if !builder.root.scenes.is_empty() => {
                // Scene 0 is the one posed into: the default, so viewers show the human.
                builder.root.scene = Some(json::Index::new(0));
                0
            }
            None => builder.push_default_scene(None, parentless).value(),
        };
        builder.root.scenes[scene].nodes.extend(added.scene_nodes);
        builder.finish()
    }
}

/// The glTF schema's checks (indices in range, required fields), but for two that
/// refuse valid files the engine only carries along: an extension it does not read being
/// required (Blender requires KHR_lights_punctual and KHR_texture_transform), an
/// accessor without a bufferView (Draco's, or zeros, which the schema allows) and a
/// texture whose image only an extension gives (EXT_texture_webp, KHR_texture_basisu).
fn check_valid(root: &json::Root) -> Result<(), ExportError> {
    use json::validation::{Error, Validate};
    check_position_accessors(root)?;
    let mut problems = Vec::new();
    root.validate(root, json::Path::new, &mut |path, error| {
        let path = path().to_string();
        let carried = (error == Error::Unsupported && path.starts_with("extensionsRequired"))
            || (error == Error::Missing
                && ((path.starts_with("accessors[") && path.ends_with(".bufferView"))
                    || (path.starts_with("textures[") && path.ends_with(".source"))));
        if !carried {
            problems.push(format!("{path}: {error}"));
        }
    });
    match problems.first() {
        None => Ok(()),
        Some(first) => Err(ExportError::Scene(format!(
            "invalid glTF: {first}{}",
            match problems.len() {
                1 => String::new(),
                n => format!(" (and {} more)", n - 1),
            }
        ))),
    }
}

/// Refuses an animation channel that targets no node (KHR_animation_pointer's, which
/// animate materials, cameras, ...): gltf-json requires the node, and would say only
/// "missing field `node`".
fn check_animation_targets(input: &serde_json::Value) -> Result<(), ExportError> {
    let animations = input.get("animations").and_then(|a| a.as_array());
    for (a, animation) in animations.into_iter().flatten().enumerate() {
        let channels = animation.get("channels").and_then(|c| c.as_array());
        for (c, channel) in channels.into_iter().flatten().enumerate() {
            if channel
                .get("target")
                .is_some_and(|t| t.get("node").is_none())
            {
                return Err(ExportError::Scene(format!(
                    "animations[{a}].channels[{c}] animates no node (a KHR_animation_pointer \
                     target?); only animations of nodes can be carried along"
                )));
            }
        }
    }
    Ok(())
}

/// Refuses a scene whose JSON holds anything the typed document does not: gltf-json
/// 1.4.1 has no room for unknown top-level properties, nor extensions on `asset`, on
/// animation channels, targets and samplers or in `accessor.sparse`, and would drop
/// them silently on writing.
fn check_nothing_dropped(input: &serde_json::Value, root: &json::Root) -> Result<(), ExportError> {
    let kept = serde_json::to_value(root).map_err(|e| ExportError::Internal(e.to_string()))?;
    match first_dropped(input, &kept, String::new()) {
        None => Ok(()),
        Some(path) => Err(ExportError::Scene(format!(
            "{path} would be lost: the glTF library the engine writes with has no place for \
             it (remove it to pose into this scene)"
        ))),
    }
}

/// The JSON path of the first entry of `input` that `kept` lost or changed, if any.
/// Numbers are compared as numbers only (the schema's 32-bit floats round); an entry
/// gltf-json leaves out as the schema's default (a null, an empty array, `mode` 4,
/// `normalized` false) loses nothing. An empty object may mean something (an extension
/// such as KHR_materials_unlit is one).
fn first_dropped(
    input: &serde_json::Value,
    kept: &serde_json::Value,
    path: String,
) -> Option<String> {
    use serde_json::Value;
    let is_default = |key: &str, value: &Value| match value {
        Value::Null => true,
        Value::Array(items) => items.is_empty(),
        _ => (key == "mode" && value == 4) || (key == "normalized" && value == false),
    };
    match (input, kept) {
        (Value::Object(entries), Value::Object(kept_entries)) => {
            entries.iter().find_map(|(key, value)| {
                let here = if path.is_empty() {
                    key.clone()
                } else {
                    format!("{path}.{key}")
                };
                match kept_entries.get(key) {
                    Some(kept_value) => first_dropped(value, kept_value, here),
                    None if is_default(key, value) => None,
                    // Name the extension lost, not the map of them.
                    None if key == "extensions" => match value {
                        Value::Object(extensions) => extensions
                            .keys()
                            .next()
                            .map(|name| format!("{here}.{name}")),
                        _ => Some(here),
                    },
                    None => Some(here),
                }
            })
        }
        (Value::Array(items), Value::Array(kept_items)) if items.len() == kept_items.len() => items
            .iter()
            .zip(kept_items)
            .enumerate()
            .find_map(|(i, (item, kept_item))| {
                first_dropped(item, kept_item, format!("{path}[{i}]"))
            }),
        (Value::Number(_), Value::Number(_)) => None,
        _ if input == kept => None,
        _ => Some(path),
    }
}

/// Refuses a primitive whose POSITION accessor does not exist: gltf-json 1.4.1's
/// validation reads that accessor without checking its index (it panicked; the one
/// index its validation takes unchecked, all others it reports).
fn check_position_accessors(root: &json::Root) -> Result<(), ExportError> {
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, primitive) in mesh.primitives.iter().enumerate() {
            let position = json::validation::Checked::Valid(json::mesh::Semantic::Positions);
            if let Some(accessor) = primitive.attributes.get(&position)
                && accessor.value() >= root.accessors.len()
            {
                return Err(ExportError::Scene(format!(
                    "invalid glTF: meshes[{m}].primitives[{p}].attributes.POSITION is accessor \
                     {}, but the file has {} accessors",
                    accessor.value(),
                    root.accessors.len()
                )));
            }
        }
    }
    Ok(())
}

/// Refuses a buffer 0 longer than the binary chunk it is: its views would read past the
/// chunk's end, into the human's data appended there.
fn check_binary_chunk(root: &json::Root, bin: &[u8]) -> Result<(), ExportError> {
    let Some(buffer) = root.buffers.first() else {
        return Ok(());
    };
    let declared = buffer.byte_length.0;
    if declared > bin.len() as u64 {
        let chunk = match bin.len() {
            0 => "the .glb has no BIN chunk".to_string(),
            n => format!("the .glb's BIN chunk has {n}"),
        };
        return Err(ExportError::Scene(format!(
            "buffer 0 declares {declared} bytes, {chunk}"
        )));
    }
    Ok(())
}

/// Refuses buffers and images in files beside the .glb: the output, written elsewhere,
/// would point at files that are not there (embedded `data:` URIs are fine).
fn check_self_contained(root: &json::Root) -> Result<(), ExportError> {
    if root.buffers.first().is_some_and(|b| b.uri.is_some()) {
        // The human's data goes into the binary chunk, which buffer 0 must be.
        return Err(ExportError::Scene(
            "buffer 0 is not the .glb's binary chunk (it has a uri); only self-contained .glb \
             scenes can be extended"
                .into(),
        ));
    }
    let external = |uri: &Option<String>| uri.as_deref().is_some_and(|u| !u.starts_with("data:"));
    let buffer = root.buffers.iter().position(|b| external(&b.uri));
    let image = root.images.iter().position(|i| external(&i.uri));
    let what = match (buffer, image) {
        (Some(k), _) => format!("buffer {k}"),
        (None, Some(k)) => format!("image {k}"),
        (None, None) => return Ok(()),
    };
    Err(ExportError::Scene(format!(
        "{what} refers to an external file; only self-contained .glb scenes can be extended"
    )))
}

/// Per node, its parent. glTF nodes form trees: a node listed as a child twice or a
/// cycle of children (which made the walk up to the root loop forever) is refused.
fn node_parents(root: &json::Root) -> Result<Vec<Option<usize>>, ExportError> {
    let name = |i: usize| match root.nodes[i].name.as_deref() {
        Some(name) => format!("{name:?}"),
        None => format!("{i} (unnamed)"),
    };
    let mut parents = vec![None; root.nodes.len()];
    for (i, node) in root.nodes.iter().enumerate() {
        for child in node.children.iter().flatten() {
            let child = child.value();
            if let Some(first) = parents[child] {
                return Err(ExportError::Scene(format!(
                    "node {} has two parents, nodes {} and {}",
                    name(child),
                    name(first),
                    name(i)
                )));
            }
            parents[child] = Some(i);
        }
    }
    // With one parent each, a walk up from a node either reaches a root or comes back to
    // a node of its own walk (a cycle). Each node is walked once (a walk from every node
    // to the root was quadratic in a scene's depth: 7.9 s for a chain of 100,000 nodes).
    #[derive(Clone, Copy, PartialEq)]
    enum Seen {
        Not,
        OnThisWalk,
        ReachesARoot,
    }
    let mut seen = vec![Seen::Not; parents.len()];
    for start in 0..parents.len() {
        let mut path = Vec::new();
        let mut cursor = Some(start);
        while let Some(i) = cursor {
            match seen[i] {
                Seen::ReachesARoot => break,
                Seen::OnThisWalk => {
                    // i is on the cycle: name its lowest-numbered node.
                    let mut lowest = i;
                    let mut j = parents[i].unwrap_or(i);
                    while j != i {
                        lowest = lowest.min(j);
                        j = parents[j].unwrap_or(i);
                    }
                    return Err(ExportError::Scene(format!(
                        "node {} is its own ancestor (a cycle of children)",
                        name(lowest)
                    )));
                }
                Seen::Not => {
                    seen[i] = Seen::OnThisWalk;
                    path.push(i);
                    cursor = parents[i];
                }
            }
        }
        for i in path {
            seen[i] = Seen::ReachesARoot;
        }
    }
    Ok(parents)
}

/// The node's transform relative to its parent; None when its rotation is no rotation
/// (a zero quaternion normalised to NaN).
fn local_matrix(node: &json::Node) -> Option<Matrix4<f64>> {
    if let Some(m) = node.matrix {
        return Some(Matrix4::from_column_slice(&m.map(f64::from)));
    }
    let t = node.translation.unwrap_or([0.0; 3]).map(f64::from);
    let r = node
        .rotation
        .map(|r| r.0)
        .unwrap_or([0.0, 0.0, 0.0, 1.0])
        .map(f64::from);
    let s = node.scale.unwrap_or([1.0; 3]).map(f64::from);
    let rotation = crate::unit_quaternion(r)?;
    let mut m = rotation.to_homogeneous();
    for c in 0..3 {
        for row in 0..3 {
            m[(row, c)] *= s[c];
        }
    }
    m[(0, 3)] = t[0];
    m[(1, 3)] = t[1];
    m[(2, 3)] = t[2];
    Some(m)
}

/// The rotation and translation of `m` with the scale of its columns taken out; None
/// when the columns are not orthogonal (shear), degenerate or mirrored. Columns that are
/// orthogonal only to 1e-4 (f32 rounding of a file's matrix) give the nearest rotation:
/// targets are taken into frame 0 by its inverse and the root node gets its quaternion,
/// which disagreed by up to 0.03 mm when they were the matrix as it was.
fn placement(m: &Matrix4<f64>) -> Option<IsometryMatrix3<f64>> {
    let mut r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    for mut column in r.column_iter_mut() {
        let length = column.norm();
        if !(length > 1e-12 && length.is_finite()) {
            return None;
        }
        column /= length;
    }
    let orthonormal = (r.transpose() * r - Matrix3::identity()).amax() < 1e-4;
    if !orthonormal || r.determinant() <= 0.0 {
        return None;
    }
    // The nearest rotation (in the Frobenius norm): U V^T of the SVD, proper as the
    // determinant is positive and the columns nearly orthonormal.
    let svd = r.svd(true, true);
    let nearest = svd.u? * svd.v_t?;
    Some(IsometryMatrix3::from_parts(
        Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        Rotation3::from_matrix_unchecked(nearest),
    ))
}
