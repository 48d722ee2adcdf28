#pragma once
/// @file synth.hpp
/// The generator of cartoon characters with exact ground truth (the demo,
/// the tests and the benchmarks use it): procedural puppets, their posing,
/// and the truth of every frame. Not part of the library's umbrella
/// (lpuppet.hpp); the root of the generated single_include/lpuppet/lpuppet_synth.hpp.

#include "synth/characters.hpp"
#include "synth/draw.hpp"
#include "synth/ground_truth.hpp"
#include "synth/posing.hpp"
