# One doctest main, compiled once; one test binary per pipeline stage, each the
# test files under tests/<stage>/ (one file mirroring each header).
find_package(doctest REQUIRED)

set(LPUPPET_TEST_DEFINITIONS
  LPUPPET_SHARED_DATA="${PROJECT_SOURCE_DIR}/../shared/data"
  LPUPPET_TEST_TMP="${CMAKE_CURRENT_BINARY_DIR}/tmp")

# Against the single header: every modular header the tests include is
# replaced by a forwarding header to single_include/lpuppet/lpuppet.hpp (the
# generator's, synth/, to single_include/lpuppet/lpuppet_synth.hpp).
if(LPUPPET_SINGLE_INCLUDE)
  set(shim_dir ${CMAKE_CURRENT_BINARY_DIR}/single_header_shims)
  file(GLOB_RECURSE modular RELATIVE ${PROJECT_SOURCE_DIR}/include CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/include/lpuppet/*.hpp)
  foreach(h IN LISTS modular)
    if(h STREQUAL "lpuppet/synth.hpp" OR h MATCHES "^lpuppet/synth/")
      file(WRITE ${shim_dir}/${h} "#pragma once\n#include <lpuppet/lpuppet_synth.hpp>\n")  # the generator's own
    elseif(NOT h STREQUAL "lpuppet/lpuppet.hpp")
      file(WRITE ${shim_dir}/${h} "#pragma once\n#include <lpuppet/lpuppet.hpp>\n")
    endif()
  endforeach()
endif()

# The doctest main also carries the precompiled header that every test target
# reuses: the heavy dependency headers (and, against the single header,
# lpuppet itself) are parsed once instead of once a test file.
option(LPUPPET_TEST_PCH "Precompile the heavy headers of the tests" ON)
set(LPUPPET_TEST_PCH_HEADERS <doctest/doctest.h> <Eigen/Core> <Eigen/Dense> <Eigen/Sparse> <opencv2/core.hpp>
    <opencv2/imgproc.hpp> <nlohmann/json.hpp>)
if(LPUPPET_SINGLE_INCLUDE)
  list(APPEND LPUPPET_TEST_PCH_HEADERS <lpuppet/lpuppet.hpp>)
endif()

function(lpuppet_test_settings target)
  target_link_libraries(${target} PRIVATE lpuppet::lpuppet doctest::doctest lpuppet_warnings)
  target_compile_definitions(${target} PRIVATE ${LPUPPET_TEST_DEFINITIONS})
  if(LPUPPET_SINGLE_INCLUDE)
    target_include_directories(${target} AFTER PRIVATE ${shim_dir})
  endif()
endfunction()

add_library(lpuppet_doctest_main OBJECT doctest_main.cpp)
lpuppet_test_settings(lpuppet_doctest_main)
if(LPUPPET_TEST_PCH)
  add_library(lpuppet_test_pch OBJECT pch.cpp)
  lpuppet_test_settings(lpuppet_test_pch)
  target_precompile_headers(lpuppet_test_pch PRIVATE ${LPUPPET_TEST_PCH_HEADERS})
endif()

set(LPUPPET_TEST_STAGES core model render io synth solve energy match segment fit apps)
foreach(stage IN LISTS LPUPPET_TEST_STAGES)
  file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${stage}/*.cpp)
  if(NOT sources)
    continue()
  endif()
  add_executable(test_${stage} ${sources} $<TARGET_OBJECTS:lpuppet_doctest_main>)
  lpuppet_test_settings(test_${stage})
  if(LPUPPET_TEST_PCH)
    target_precompile_headers(test_${stage} REUSE_FROM lpuppet_test_pch)
  endif()
  add_test(NAME ${stage} COMMAND test_${stage} --no-intro=true)
  # Stages that fit whole characters are integration tests: the sanitizer and
  # single-header passes of .ci/run run the unit tests only.
  if(stage STREQUAL "fit")
    set_tests_properties(${stage} PROPERTIES LABELS integration)
  else()
    set_tests_properties(${stage} PROPERTIES LABELS unit)
  endif()
endforeach()
