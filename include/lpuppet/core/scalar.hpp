#pragma once
/// @file scalar.hpp
/// value_of(s): the plain value of a scalar, for branching (floor, comparisons,
/// cell choice) in code templated on the scalar. Dual numbers overload it.
namespace lpuppet {
inline double value_of(double v) { return v; }
inline double value_of(float v) { return static_cast<double>(v); }
}  // namespace lpuppet
