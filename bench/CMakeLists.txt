# Benchmarks: each reports its figures against a peer measured in the same run.
find_package(Ceres QUIET)

function(lpuppet_bench name)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE lpuppet::lpuppet lpuppet_warnings)
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR}/tests)
  target_compile_definitions(${name} PRIVATE LPUPPET_SHARED_DATA="${PROJECT_SOURCE_DIR}/../shared/data")
endfunction()

lpuppet_bench(bench_model bench_model.cpp)
lpuppet_bench(bench_segment bench_segment.cpp)
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/bench_match.cpp)
  lpuppet_bench(bench_match bench_match.cpp)
endif()

if(Ceres_FOUND)
  lpuppet_bench(bench_solver bench_solver.cpp)
  target_link_libraries(bench_solver PRIVATE Ceres::ceres)
  target_compile_definitions(bench_solver PRIVATE LPUPPET_WITH_CERES=1)
else()
  message(STATUS "Ceres not found (Debian: libceres-dev): bench_solver is built without its peer")
  lpuppet_bench(bench_solver bench_solver.cpp)
endif()
