#pragma once
/// @file lpuppet.hpp
/// Umbrella header: the whole toolkit, stage by stage. It is also the root of
/// the generated single header (tools/amalgamate).

// core: image, geometry, errors
#include "core/error.hpp"
#include "core/geometry.hpp"
#include "core/image.hpp"

// model: the puppet, its meshes, weights and skinning (SPEC §1)
#include "model/build.hpp"
#include "model/lbs.hpp"
#include "model/mesh.hpp"
#include "model/pose.hpp"
#include "model/puppet.hpp"
#include "model/triangulate.hpp"
#include "model/weights.hpp"

// render: P(Θ) with the inverse map (SPEC §1)
#include "render/rasterize.hpp"

// io: puppet folders, images, poses (SPEC §6, §7)
#include "io/image_io.hpp"
#include "io/pose_io.hpp"
#include "io/puppet_io.hpp"

// synth: the generated characters (demo, tests, benchmarks)
#include "synth/characters.hpp"
