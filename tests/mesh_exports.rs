//! The mesh and point exports read back: the GLB's JSON chunk and buffer
//! describe exactly the mesh and cloud written (accessors, bufferViews,
//! alignment, camera orientation), PLY vertices re-read with the crate's
//! reader, the rasteriser's silhouette of a sphere matches the disk
//! the camera must see, and splatted points land where they project.

use instant3d::geometry::{look_at, Camera};
use instant3d::io::gltf::{read_glb, write_glb_mesh, write_glb_points, GltfCamera};
use instant3d::io::json::Json;
use instant3d::io::ply::{read_ply, write_ply_mesh, write_ply_oriented, OrientedPoint};
use instant3d::mesh::raster::{iou, rasterize};
use instant3d::mesh::{extract_isosurface, GridOptions, Mesh};
use nalgebra::{UnitQuaternion, Vector2, Vector3};

fn sphere_mesh(radius: f32, resolution: usize) -> Mesh {
    let options = GridOptions { resolution, min: [-1.0; 3], max: [1.0; 3], iso_level: 0.0, threads: 2 };
    let mut mesh =
        extract_isosurface(&|p| radius - (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt(), &options).unwrap();
    mesh.compute_normals();
    // Colour by height, so colours are not all the same.
    mesh.colours = mesh.positions.iter().map(|p| [((p[2] / radius * 0.5 + 0.5) * 255.0) as u8, 128, 30]).collect();
    mesh
}

fn usize_of(json: &Json, key: &str) -> usize {
    json.get(key).and_then(Json::as_f64).unwrap_or_else(|| panic!("no {key} in {json:?}")) as usize
}

/// Bytes of accessor `index`, checked against its bufferView and the buffer.
fn accessor_bytes<'a>(doc: &Json, bin: &'a [u8], index: usize, element_size: usize) -> (&'a [u8], usize) {
    let accessor = &doc.get("accessors").and_then(Json::as_array).unwrap()[index];
    let view = &doc.get("bufferViews").and_then(Json::as_array).unwrap()[usize_of(accessor, "bufferView")];
    let (offset, length, count) =
        (usize_of(view, "byteOffset"), usize_of(view, "byteLength"), usize_of(accessor, "count"));
    assert_eq!(offset % 4, 0, "bufferView at {offset} is not 4-byte aligned");
    assert_eq!(length, count * element_size, "bufferView length for {count} elements of {element_size} bytes");
    assert!(offset + length <= bin.len());
    (&bin[offset..offset + length], count)
}

fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
}

#[test]
fn glb_mesh_reads_back_as_the_mesh_written() {
    let mesh = sphere_mesh(0.6, 20);
    let bytes = write_glb_mesh(&mesh).unwrap();
    assert_eq!(bytes.len() % 4, 0);
    let (doc, bin) = read_glb("mesh.glb", &bytes).unwrap();
    assert_eq!(doc.get("asset").and_then(|a| a.get("version")).and_then(Json::as_str), Some("2.0"));
    assert_eq!(usize_of(&doc.get("buffers").and_then(Json::as_array).unwrap()[0], "byteLength"), bin.len());
    let primitive =
        &doc.get("meshes").and_then(Json::as_array).unwrap()[0].get("primitives").and_then(Json::as_array).unwrap()[0];
    assert_eq!(usize_of(primitive, "mode"), 4);
    let attributes = primitive.get("attributes").unwrap();
    let (positions, n) = accessor_bytes(&doc, &bin, usize_of(attributes, "POSITION"), 12);
    assert_eq!(n, mesh.num_vertices());
    assert_eq!(f32s(positions), mesh.positions.iter().flatten().copied().collect::<Vec<_>>());
    // POSITION carries the bounds glTF requires.
    let accessor = &doc.get("accessors").and_then(Json::as_array).unwrap()[usize_of(attributes, "POSITION")];
    let (lo, hi) = mesh.bounds().unwrap();
    let bound = |key: &str| {
        accessor
            .get(key)
            .and_then(Json::as_array)
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() as f32)
            .collect::<Vec<_>>()
    };
    assert_eq!((bound("min"), bound("max")), (lo.to_vec(), hi.to_vec()));
    let (normals, _) = accessor_bytes(&doc, &bin, usize_of(attributes, "NORMAL"), 12);
    assert_eq!(f32s(normals), mesh.normals.iter().flatten().copied().collect::<Vec<_>>());
    let colour_accessor = &doc.get("accessors").and_then(Json::as_array).unwrap()[usize_of(attributes, "COLOR_0")];
    assert_eq!(colour_accessor.get("normalized").and_then(Json::as_bool), Some(true));
    let (colours, _) = accessor_bytes(&doc, &bin, usize_of(attributes, "COLOR_0"), 4);
    assert!(colours.chunks_exact(4).zip(&mesh.colours).all(|(c, m)| c[..3] == m[..] && c[3] == 255));
    let (indices, count) = accessor_bytes(&doc, &bin, usize_of(primitive, "indices"), 4);
    assert_eq!(count, mesh.num_triangles() * 3);
    let read: Vec<u32> = indices.chunks_exact(4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    assert_eq!(read, mesh.triangles.iter().flatten().copied().collect::<Vec<_>>());
    // Damaged files are refused with a reason.
    assert!(read_glb("cut.glb", &bytes[..bytes.len() - 8]).is_err());
    assert!(read_glb("mesh.ply", &write_ply_mesh(&mesh)).is_err());
    assert!(write_glb_mesh(&Mesh::default()).is_err());
}

#[test]
fn glb_points_carry_cameras_that_look_where_the_sfm_cameras_look() {
    let points: Vec<OrientedPoint> = (0..50)
        .map(|i| OrientedPoint { xyz: [i as f32 * 0.1, 0.0, 1.0], normal: [0.0, 0.0, 1.0], rgb: [i as u8, 0, 255] })
        .collect();
    let target = Vector3::new(0.2, 0.1, 0.0);
    let eyes = [Vector3::new(3.0, 0.0, 1.0), Vector3::new(0.0, -4.0, 2.0)];
    let camera = Camera::pinhole(500.0, 400.0, 320.0, 240.0, 640, 480);
    let cameras: Vec<GltfCamera> = eyes
        .iter()
        .enumerate()
        .map(|(i, eye)| GltfCamera {
            name: format!("c{i}"),
            camera: camera.clone(),
            cam_from_world: look_at(eye, &target, &Vector3::z()),
        })
        .collect();
    let (doc, bin) = read_glb("points.glb", &write_glb_points(&points, &cameras).unwrap()).unwrap();
    let primitive =
        &doc.get("meshes").and_then(Json::as_array).unwrap()[0].get("primitives").and_then(Json::as_array).unwrap()[0];
    assert_eq!(usize_of(primitive, "mode"), 0);
    let (positions, n) = accessor_bytes(&doc, &bin, usize_of(primitive.get("attributes").unwrap(), "POSITION"), 12);
    assert_eq!(n, 50);
    assert_eq!(f32s(positions)[3 * 7], 0.7);
    let gltf_cameras = doc.get("cameras").and_then(Json::as_array).unwrap();
    assert_eq!(gltf_cameras.len(), 2);
    let perspective = gltf_cameras[0].get("perspective").unwrap();
    let yfov = perspective.get("yfov").and_then(Json::as_f64).unwrap();
    assert!((yfov - 2.0 * (240.0f64 / 400.0).atan()).abs() < 1e-12);
    assert!((perspective.get("aspectRatio").and_then(Json::as_f64).unwrap() - 640.0 / 480.0).abs() < 1e-12);
    let nodes = doc.get("nodes").and_then(Json::as_array).unwrap();
    let scene_nodes =
        doc.get("scenes").and_then(Json::as_array).unwrap()[0].get("nodes").and_then(Json::as_array).unwrap();
    assert_eq!(scene_nodes.len(), nodes.len());
    for (i, eye) in eyes.iter().enumerate() {
        let node = &nodes[i + 1];
        assert_eq!(usize_of(node, "camera"), i);
        let t: Vec<f64> =
            node.get("translation").and_then(Json::as_array).unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert!((Vector3::new(t[0], t[1], t[2]) - eye).norm() < 1e-9);
        let q: Vec<f64> =
            node.get("rotation").and_then(Json::as_array).unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let rotation = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]));
        // glTF cameras look down local -Z with +Y up.
        let forward = rotation * -Vector3::z();
        assert!((forward - (target - eye).normalize()).norm() < 1e-9, "camera {i} looks along {forward:?}");
        let up = rotation * Vector3::y();
        assert!(up.z > 0.0, "camera {i} is upside down: up {up:?}");
    }
}

#[test]
fn ply_exports_read_back_with_their_vertices() {
    let mesh = sphere_mesh(0.5, 12);
    let read = read_ply("mesh.ply", &write_ply_mesh(&mesh)).unwrap();
    assert_eq!(read.len(), mesh.num_vertices());
    assert!(read.iter().zip(&mesh.positions).zip(&mesh.colours).all(|((r, p), c)| r.xyz == *p && r.rgb == *c));
    let points = vec![OrientedPoint { xyz: [1.0, 2.0, 3.0], normal: [0.0, 1.0, 0.0], rgb: [9, 8, 7] }];
    let read = read_ply("points.ply", &write_ply_oriented(&points)).unwrap();
    assert_eq!((read[0].xyz, read[0].rgb), ([1.0, 2.0, 3.0], [9, 8, 7]));
}

/// A sphere seen from outside is a disk of angular radius asin(R / d); at
/// 120 px across, the staircase and the inscribed facets cost a few
/// percent of IoU at most.
const SPHERE_SILHOUETTE_MIN_IOU: f64 = 0.97;

#[test]
fn sphere_silhouette_is_the_disk_the_camera_sees() {
    let radius = 0.6f32;
    let mesh = sphere_mesh(radius, 40);
    let eye = Vector3::new(2.5, 0.5, 0.8);
    let pose = look_at(&eye, &Vector3::zeros(), &Vector3::z());
    let camera = Camera::pinhole(150.0, 150.0, 64.0, 60.0, 128, 120);
    let raster = rasterize(&mesh, &camera, &pose).unwrap();
    let half_angle = (radius as f64 / eye.norm()).asin();
    let truth: Vec<bool> = (0..120)
        .flat_map(|y| (0..128).map(move |x| (x, y)))
        .map(|(x, y)| {
            let ray = camera.ray_from_img(&Vector2::new(x as f64 + 0.5, y as f64 + 0.5));
            ray.z.acos() < half_angle
        })
        .collect();
    let score = iou(&raster.coverage(), &truth).unwrap();
    assert!(score >= SPHERE_SILHOUETTE_MIN_IOU, "IoU {score}");
    // The depth at the centre pixel is the distance to the near side.
    let centre = raster.depth[(60 * 128 + 64) as usize];
    assert!((centre as f64 - (eye.norm() - radius as f64)).abs() < 0.02, "depth {centre}");
    // A camera looking away sees nothing.
    let away = look_at(&eye, &(eye * 2.0), &Vector3::z());
    assert!(rasterize(&mesh, &camera, &away).unwrap().coverage().iter().all(|c| !c));
}

/// A cloud seen through a camera: each point lands on the pixel its
/// projection falls in, the nearer of two on one pixel wins, points behind
/// the camera are not drawn, and a box drawn over it puts its corners where
/// the camera projects them.
#[test]
fn splatted_points_land_where_the_camera_projects_them_and_the_nearest_wins() {
    use instant3d::mesh::raster::{draw_box, splat_points};
    let camera = Camera::pinhole(100.0, 100.0, 50.0, 40.0, 100, 80);
    let pose = look_at(&Vector3::new(0.0, -5.0, 0.0), &Vector3::zeros(), &Vector3::z());
    let point = |xyz: [f32; 3], rgb: [u8; 3]| OrientedPoint { xyz, normal: [0.0, -1.0, 0.0], rgb };
    let pixel_of = |xyz: [f32; 3]| {
        let px = camera
            .img_from_cam(&pose.transform_point(&Vector3::new(xyz[0] as f64, xyz[1] as f64, xyz[2] as f64)))
            .unwrap();
        (px.x.floor() as u32, px.y.floor() as u32)
    };
    let (near, far, off) = ([0.5f32, -1.0, 0.3], [0.75f32, 1.0, 0.45], [0.2f32, -9.0, 0.0]);
    // near and far project onto the same pixel (same x/depth and z/depth ratios).
    assert_eq!(pixel_of(near), pixel_of(far));
    let points = [point(far, [0, 0, 255]), point(near, [255, 0, 0]), point(off, [0, 255, 0])];
    let (mut image, seen) = splat_points(&points, &camera, &pose, 0, [10, 10, 10]);
    assert_eq!(seen, 2, "the point behind the camera is not seen");
    let at = |image: &instant3d::io::image::DecodedImage, (x, y): (u32, u32)| {
        image.rgba[((y * image.width + x) * 4) as usize..][..3].to_vec()
    };
    assert_eq!(at(&image, pixel_of(near)), vec![255, 0, 0]);
    let drawn = image.rgba.chunks_exact(4).filter(|p| p[..3] != [10, 10, 10]).count();
    assert_eq!(drawn, 1);
    draw_box(&mut image, &camera, &pose, [-0.98, -1.0, -0.98], [0.98, 1.0, 0.98], [0, 255, 0]);
    // The near face's corner (-0.98, -1, -0.98), 4 in front of the camera,
    // projects to x = 50 - 100 * 0.98 / 4 = 25.5, y = 40 + 24.5 = 64.5.
    assert_eq!(pixel_of([-0.98, -1.0, -0.98]), (25, 64));
    assert_eq!(at(&image, (25, 64)), vec![0, 255, 0]);
    assert_eq!(at(&image, (50, 40)), vec![10, 10, 10], "the box's inside stays as it was");
}
