# One doctest main, compiled once; one test binary per pipeline stage, each the
# test files under tests/<stage>/ (one file mirroring each header).
find_package(doctest REQUIRED)
include(doctest)

add_library(lpuppet_doctest_main OBJECT doctest_main.cpp)
target_link_libraries(lpuppet_doctest_main PUBLIC doctest::doctest lpuppet_warnings)

# Against the single header: every modular header the tests include is
# replaced by a forwarding header to single_include/lpuppet/lpuppet.hpp.
if(LPUPPET_SINGLE_INCLUDE)
  set(shim_dir ${CMAKE_CURRENT_BINARY_DIR}/single_header_shims)
  file(GLOB_RECURSE modular RELATIVE ${PROJECT_SOURCE_DIR}/include CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/include/lpuppet/*.hpp)
  foreach(h IN LISTS modular)
    if(NOT h STREQUAL "lpuppet/lpuppet.hpp")
      file(WRITE ${shim_dir}/${h} "#pragma once\n#include <lpuppet/lpuppet.hpp>\n")
    endif()
  endforeach()
endif()

set(LPUPPET_TEST_STAGES core model render io synth solve energy match segment fit apps)
foreach(stage IN LISTS LPUPPET_TEST_STAGES)
  file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${stage}/*.cpp)
  if(NOT sources)
    continue()
  endif()
  add_executable(test_${stage} ${sources} $<TARGET_OBJECTS:lpuppet_doctest_main>)
  target_link_libraries(test_${stage} PRIVATE lpuppet::lpuppet doctest::doctest lpuppet_warnings)
  if(LPUPPET_SINGLE_INCLUDE)
    target_include_directories(test_${stage} AFTER PRIVATE ${shim_dir})
  endif()
  target_compile_definitions(test_${stage} PRIVATE
    LPUPPET_SHARED_DATA="${PROJECT_SOURCE_DIR}/../shared/data"
    LPUPPET_TEST_TMP="${CMAKE_CURRENT_BINARY_DIR}/tmp_${stage}")
  add_test(NAME ${stage} COMMAND test_${stage} --no-intro=true)
  # Stages that fit whole characters are integration tests: the sanitizer and
  # single-header passes of .ci/run run the unit tests only.
  if(stage STREQUAL "fit")
    set_tests_properties(${stage} PROPERTIES LABELS integration)
  else()
    set_tests_properties(${stage} PROPERTIES LABELS unit)
  endif()
endforeach()
