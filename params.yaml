# Parameters of the data stages (subjects, renders, dataset@v1..v4). Defaults are at the paper's
# scale: 3,000 training samples per version and five test sets of the same 100 subjects.
# Tests and quick runs shrink the counts with an override copy of this file, never by editing it.

subjects:
  seed: 2025
  n_train: 3000
  n_val: 150
  n_test: 100
  generator:
    families: [dendritic, ring, ring_spokes, grid, cells, star, mixture]
    family_weights: null          # uniform
    min_nodes: 3
    max_nodes: 16
    size_range: [0.08, 0.18]      # tube radius, for edges about 1 long
    virtual_prob: 0.7
    operator_weights: {link: 0.5, merge: 0.25, offlink: 0.25}
    perpendicular_tol_deg: 25.0
    min_node_gap: 0.35
    max_extent_ratio: 40.0
    max_attempts: 200

renders:
  seed: 7
  workers: 2
  decode_cells_per_radius: 2.0    # decoder grid cells across the thinnest tube's radius
  decode_resolution: [24, 96]     # fewest and most grid cells along the longest side
  decode_remesh: false            # the decoder's isotropic remeshing: 4x the cost, same picture
  decode_retries: 2               # finer grids (x1.6 each) when a built surface has the wrong topology
  max_failed_fraction: 0.02
  modes:
    train: [line, shaded, overlay]
    val: [line, shaded, overlay]
    test: [line, shaded, overlay, sketch, sketch_overlay, scan]
  camera:
    azimuth: [0.0, 360.0]
    elevation: [15.0, 60.0]
    roll: [-8.0, 8.0]
    fill: [0.7, 0.85]
    min_node_gap_px: 14.0
    attempts: 20
  style:
    size: 750
    line_width: 2.0
    crease_deg: 50.0
    min_stroke: 6.0
    depth_eps: 0.02
    shade_range: [40, 235]
    overlay_lightness: 0.55
    stroke_len: [60.0, 220.0]
    wobble: 1.6
    overshoot: [1.0, 8.0]
    pressure: [0.5, 1.4]
    double_prob: 0.15
    scan_rotation: 3.0
    scan_blur: [0.5, 1.1]
    scan_noise: 5.0
    scan_light: [0.78, 1.0]

dataset:
  common:
    sheet_count: 16
    sheet_columns: 4
    sheet_thumb: 300
  # One section per version: dvc.yaml makes dataset@vN depend on dataset.versions.vN and on
  # its prompt's text only, so changing one version's prompt reruns that version alone.
  versions:
    v1: {prompt: TextSimple, images: [line], test_images: ["{treatment}"]}
    v2: {prompt: TextExact, images: [line], test_images: ["{treatment}"]}
    v3: {prompt: TextDetailed, images: [line, shaded], test_images: ["{treatment}", shaded]}
    v4: {prompt: TextDetailed, images: [overlay], test_images: ["{treatment}"]}
