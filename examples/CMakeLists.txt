file(GLOB LPUPPET_CLI_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cli/*.cpp)
add_executable(lpuppet_cli ${LPUPPET_CLI_SOURCES})
set_target_properties(lpuppet_cli PROPERTIES OUTPUT_NAME lpuppet RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})
target_link_libraries(lpuppet_cli PRIVATE lpuppet::lpuppet lpuppet_warnings)

# Small single-purpose examples, one file each.
foreach(example draw_matches segment_frame)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${example}.cpp)
    add_executable(${example} ${example}.cpp)
    target_link_libraries(${example} PRIVATE lpuppet::lpuppet lpuppet_warnings)
  endif()
endforeach()
