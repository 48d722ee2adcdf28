#pragma once
/// @file version.hpp
/// The library's version (CMakeLists.txt reads it from here).
#define LPUPPET_VERSION_MAJOR 0
#define LPUPPET_VERSION_MINOR 2
#define LPUPPET_VERSION_PATCH 0
#define LPUPPET_VERSION "0.2.0"
