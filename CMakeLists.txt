cmake_minimum_required(VERSION 3.16)
file(STRINGS "${CMAKE_CURRENT_SOURCE_DIR}/include/lpuppet/version.hpp" lpuppet_version_line
     REGEX "^#define LPUPPET_VERSION \"[0-9.]+\"$")
string(REGEX MATCH "[0-9]+\\.[0-9]+\\.[0-9]+" lpuppet_version "${lpuppet_version_line}")
project(lpuppet VERSION ${lpuppet_version} LANGUAGES CXX
        DESCRIPTION "Pose capture of hand-drawn cartoon characters with layered puppets")

option(LPUPPET_BUILD_TESTS "Build the doctest suite" ${PROJECT_IS_TOP_LEVEL})
option(LPUPPET_BUILD_EXAMPLES "Build the lpuppet command-line tool and examples" ${PROJECT_IS_TOP_LEVEL})
option(LPUPPET_BUILD_BENCH "Build the benchmarks" OFF)
option(LPUPPET_SINGLE_INCLUDE "Point the lpuppet target at single_include/ (the generated single header)" OFF)
option(LPUPPET_SANITIZE "Build tests and examples with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)

include(GNUInstallDirs)
include(CMakePackageConfigHelpers)

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs videoio features2d)
find_path(NANOFLANN_INCLUDE_DIR nanoflann.hpp REQUIRED)
find_package(nlohmann_json 3.2 REQUIRED)
find_package(GIF REQUIRED)  # io/gif.hpp (Debian libgif-dev)

if(LPUPPET_SINGLE_INCLUDE)
  set(LPUPPET_INCLUDE_SRC "${PROJECT_SOURCE_DIR}/single_include")
else()
  set(LPUPPET_INCLUDE_SRC "${PROJECT_SOURCE_DIR}/include")
endif()

add_library(lpuppet INTERFACE)
add_library(lpuppet::lpuppet ALIAS lpuppet)
target_compile_features(lpuppet INTERFACE cxx_std_17)
target_include_directories(lpuppet INTERFACE
  $<BUILD_INTERFACE:${LPUPPET_INCLUDE_SRC}>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_include_directories(lpuppet SYSTEM INTERFACE
  $<BUILD_INTERFACE:${NANOFLANN_INCLUDE_DIR}>
  $<BUILD_INTERFACE:${OpenCV_INCLUDE_DIRS}>)
target_link_libraries(lpuppet INTERFACE Eigen3::Eigen ${OpenCV_LIBS} nlohmann_json::nlohmann_json GIF::GIF)
find_package(Threads REQUIRED)
target_link_libraries(lpuppet INTERFACE Threads::Threads)

# ---- install / export -------------------------------------------------------
install(TARGETS lpuppet EXPORT lpuppetTargets)
install(DIRECTORY include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(EXPORT lpuppetTargets NAMESPACE lpuppet:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/lpuppet)
configure_package_config_file(cmake/lpuppetConfig.cmake.in
  ${PROJECT_BINARY_DIR}/lpuppetConfig.cmake
  INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/lpuppet)
write_basic_package_version_file(${PROJECT_BINARY_DIR}/lpuppetConfigVersion.cmake
  COMPATIBILITY SameMinorVersion ARCH_INDEPENDENT)
install(FILES ${PROJECT_BINARY_DIR}/lpuppetConfig.cmake ${PROJECT_BINARY_DIR}/lpuppetConfigVersion.cmake
  DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/lpuppet)

# ---- warnings for our own targets -------------------------------------------
add_library(lpuppet_warnings INTERFACE)
target_compile_options(lpuppet_warnings INTERFACE -Wall -Wextra -Wpedantic)
if(LPUPPET_SANITIZE)
  target_compile_options(lpuppet_warnings INTERFACE -fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  target_link_options(lpuppet_warnings INTERFACE -fsanitize=address,undefined)
endif()

if(LPUPPET_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(LPUPPET_BUILD_EXAMPLES)
  add_subdirectory(examples)
endif()
if(LPUPPET_BUILD_BENCH)
  add_subdirectory(bench)
endif()
