"""COLMAP 4.2 through pycolmap, for `cargo xtask bench sfm` (xtask/src/bench_sfm_peers.rs).

  colmap42.py features DB IMAGES THREADS MAX_SIDE MAX_FEATURES
      SIFT extraction (CPU, one SIMPLE_RADIAL camera) and exhaustive matching into DB.
  colmap42.py incremental|global DB IMAGES THREADS OUT
      the incremental mapper or the global one (GLOMAP's, now in COLMAP) on DB; the
      largest model goes to OUT as text (cameras/images/points3D.txt, rigs/frames.txt).

Each mode ends with one line the bench reads, `colmap42 key=value ...`, giving the
wall seconds of each stage measured here (extraction_s, matching_s, mapping_s).
"""

import os
import sys
import time

import pycolmap


def features(db, images, threads, max_side, max_features):
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "SIMPLE_RADIAL"
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.use_gpu = False
    extraction.num_threads = threads
    extraction.max_image_size = max_side
    extraction.sift.max_num_features = max_features
    start = time.perf_counter()
    pycolmap.extract_features(
        db,
        images,
        camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=reader,
        extraction_options=extraction,
        device=pycolmap.Device.cpu,
    )
    extraction_s = time.perf_counter() - start
    matching = pycolmap.FeatureMatchingOptions()
    matching.use_gpu = False
    matching.num_threads = threads
    start = time.perf_counter()
    pycolmap.match_exhaustive(db, matching_options=matching, device=pycolmap.Device.cpu)
    matching_s = time.perf_counter() - start
    print(f"colmap42 extraction_s={extraction_s:.3f} matching_s={matching_s:.3f}", flush=True)


def mapping(mode, db, images, threads, out):
    sparse = os.path.join(os.path.dirname(out), "sparse-" + mode)
    os.makedirs(sparse, exist_ok=True)
    start = time.perf_counter()
    if mode == "incremental":
        options = pycolmap.IncrementalPipelineOptions()
        options.num_threads = threads
        models = pycolmap.incremental_mapping(db, images, sparse, options=options)
    else:
        options = pycolmap.GlobalPipelineOptions()
        options.num_threads = threads
        options.mapper.num_threads = threads
        options.mapper.global_positioning.use_gpu = False
        options.mapper.bundle_adjustment.ceres.use_gpu = False
        models = pycolmap.global_mapping(db, images, sparse, options=options)
    mapping_s = time.perf_counter() - start
    if not models:
        print(f"colmap42 mapping_s={mapping_s:.3f} models=0 registered=0", flush=True)
        sys.exit(2)
    best = max(models.values(), key=lambda r: r.num_reg_images())
    os.makedirs(out, exist_ok=True)
    best.write_text(out)
    dropped = keep_registered(os.path.join(out, "images.txt"), set(best.reg_image_ids()))
    print(
        f"colmap42 mapping_s={mapping_s:.3f} models={len(models)} registered={best.num_reg_images()}"
        f" points={best.num_points3D()} unregistered_dropped={dropped}",
        flush=True,
    )


def keep_registered(path, registered):
    """Drops the images without a pose from images.txt (a COLMAP 4 model may list
    every image of its frames; eval-sfm, like COLMAP 3.8's files, expects only
    posed ones). Returns how many were dropped."""
    with open(path) as f:
        lines = f.read().splitlines()
    header = [l for l in lines if l.startswith("#")]
    data = [l for l in lines if not l.startswith("#")]
    kept, dropped = [], 0
    for i in range(0, len(data) - 1, 2):
        if int(data[i].split()[0]) in registered:
            kept += data[i : i + 2]
        else:
            dropped += 1
    if dropped:
        with open(path, "w") as f:
            f.write("\n".join(header + kept) + "\n")
    return dropped


def main():
    mode = sys.argv[1] if len(sys.argv) > 1 else ""
    print(f"pycolmap {pycolmap.__version__} ({pycolmap.COLMAP_version})", flush=True)
    if mode == "features" and len(sys.argv) == 7:
        features(sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6]))
    elif mode in ("incremental", "global") and len(sys.argv) == 6:
        mapping(mode, sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5])
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main()
