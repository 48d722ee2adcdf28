#pragma once
/// @file lpuppet.hpp
/// Umbrella header: the whole toolkit, stage by stage. It is also the root of
/// the generated single header (tools/amalgamate). The generator of test
/// characters has its own: synth.hpp.

#include "version.hpp"

// core: dual numbers, images, geometry, errors, threads
#include "core/dual.hpp"
#include "core/error.hpp"
#include "core/geometry.hpp"
#include "core/image.hpp"
#include "core/nearest_pixel.hpp"
#include "core/parallel.hpp"
#include "core/scalar.hpp"

// model: the puppet, its meshes, weights and skinning (docs/method.md §2)
#include "model/build.hpp"
#include "model/lbs.hpp"
#include "model/mesh.hpp"
#include "model/pose.hpp"
#include "model/puppet.hpp"
#include "model/triangulate.hpp"
#include "model/weights.hpp"

// render: P(Θ) with the inverse map (docs/method.md §2), contact sheets
#include "render/contact_sheet.hpp"
#include "render/rasterize.hpp"

// solve: residual blocks, robust losses, Levenberg–Marquardt
#include "solve/cost.hpp"
#include "solve/levenberg_marquardt.hpp"
#include "solve/loss.hpp"
#include "solve/problem.hpp"

// energy: the terms of the dense registration (docs/method.md §3)
#include "energy/arap.hpp"
#include "energy/blur.hpp"
#include "energy/chained_cost.hpp"
#include "energy/color.hpp"
#include "energy/correspondence.hpp"
#include "energy/joint.hpp"
#include "energy/skinned_point.hpp"

// match: keypoints, descriptors, KD-tree matching and voting (docs/method.md §5)
#include "match/descriptors.hpp"
#include "match/keypoints.hpp"
#include "match/nearest.hpp"
#include "match/voting.hpp"

// segment: max-flow, α-expansion, layer segmentation, soft masks (docs/method.md §6)
#include "segment/alpha_expansion.hpp"
#include "segment/layers.hpp"
#include "segment/maxflow.hpp"
#include "segment/soft_masks.hpp"

// fit: registration of a puppet to a frame (docs/method.md §7), many frames as one job (docs/method.md §8)
#include "fit/bare_pixels.hpp"
#include "fit/baselines.hpp"
#include "fit/capture.hpp"
#include "fit/dense_registration.hpp"
#include "fit/sequence.hpp"
#include "fit/target_frame.hpp"
#include "fit/texture_completion.hpp"

// apps: in-betweens, motion transfer, edit propagation (docs/method.md §9)
#include "apps/animate.hpp"
#include "apps/propagate.hpp"
#include "apps/retarget.hpp"

// io: puppet folders, images, poses, video frames, GIFs and videos, timing and retarget maps (docs/method.md §10)
#include "io/frame_io.hpp"
#include "io/gif.hpp"
#include "io/image_io.hpp"
#include "io/pose_io.hpp"
#include "io/puppet_io.hpp"
#include "io/retarget_map_io.hpp"
#include "io/timing_io.hpp"
#include "io/video_frames.hpp"
#include "io/video_writer.hpp"

// The generator of cartoon characters (synth/) is not part of the library's
// umbrella: lpuppet/synth.hpp.
