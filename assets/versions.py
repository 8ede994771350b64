"""One version table: the code version of every asset (Dagster ``code_version``) and of every
fingerprint stamp recorded on its materialisations (see assets.registration).

Bump an asset's entry when its logic changes so that existing stores re-derive exactly that asset
and what depends on it: e.g. a new similarity acceptance rule bumps ``similarity_edge`` and re-fits
every edge from the stored 3D-3D matches, without re-matching or re-reconstructing anything.
"""

from __future__ import annotations

from pipeline.common import store as names

VERSIONS: dict[str, str] = {
    names.FRAMES: "2",  # 2: PyAV decoding (presentation times, display rotation, seeking)
    names.NARRATION: "2",
    # 2: XFeat keypoints refined to sub-pixel. The default cross-video SIFT (alignment_features) does not carry
    # this version: a change that reaches the SIFT preset must bump ALIGNMENT_FEATURES too
    names.LOCAL_FEATURES: "2",
    names.FEATURE_MATCHES: "2",  # 2: sequential + retrieval pairs
    # 2: the model sanity check; 3: the bundle-adjustment schedule for video; 4: the final robust bundle adjustment;
    # 5: the fallback features for a model that keeps too few frames (a change to
    # pipeline.reconstruction.fallback.FALLBACK_PRESETS must bump this too, and so must a change of the default
    # SfmConfig.final_ba_camera_model or final_ba_upgrade_min_frames); 6: the final adjustment refines an OPENCV
    # camera in models of 10 frames or more; 7: the final adjustment stops at 25 iterations
    # (SfmConfig.final_ba_iterations); 8: XFeat's matches verified with at most 500 RANSAC trials per pair
    # (pipeline.reconstruction.sfm.VERIFICATION_TRIALS)
    names.SFM_MODEL: "8",
    names.GLOBAL_DESCRIPTORS: "1",
    names.ALIGNMENT_FEATURES: "2",  # 2: SIFT without the upsampled octave (ALIGNMENT_FEATURE_OPTIONS)
    names.TRAINING_POINTS: "4",  # 4: hands detected inside each narration segment's window
    # 2: epipolar fallback where the dense field failed; 3: SIFT alignment features (default); 4: the fallback
    # wherever the field keeps under 15 matches, fitted on ratio-tested matches
    names.MATCHES_3D: "4",
    # 3: edge verification; 4: a reprojection-scored RANSAC where the 3D one finds no edge (inlier_metric)
    names.SIMILARITY_EDGE: "4",
    names.SFM_REPORT: "1",
    names.ALIGNMENT_GRAPH: "2",
    # 2: bundle-adjusted with cross-video tracks (pipeline.alignment.joint_refinement); 3: 10 Ceres iterations
    names.MERGED_MODEL: "3",
    names.GROUNDING_DATA: "1",
    names.PHRASE_LOCATIONS: "1",
    names.GROUNDING_MODEL: "1",
}
