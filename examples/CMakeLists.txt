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

# The tool's options: every option of `lpuppet fit` is accepted (the run then
# stops at the missing puppet folder), and a bad value and an unknown option
# are refused by name. Each test passes on the line it prints.
if(LPUPPET_BUILD_TESTS)
  set(cli_missing ${CMAKE_CURRENT_BINARY_DIR}/no_such_puppet)
  set(cli_fit lpuppet_cli fit --puppet ${cli_missing} --out ${CMAKE_CURRENT_BINARY_DIR}/cli_out)
  add_test(NAME cli_fit_accepts_every_option
           COMMAND ${cli_fit} --bare-weight 0.5 --pair-weight 1 --iterations 3 --threads 2 --seed 4 --grid 3
                   --from reference --first-match drawing --model layered-rigid --background 255,255,255 --masks ${CMAKE_CURRENT_BINARY_DIR}
                   --track ${cli_missing}/points.json --order given --start ${cli_missing}/poses.json --only frame --every 2
                   --quiet --no-texture frame.png)
  set_tests_properties(cli_fit_accepts_every_option PROPERTIES PASS_REGULAR_EXPRESSION "no_such_puppet: puppet folder not found")
  add_test(NAME cli_fit_refuses_a_negative_bare_weight COMMAND ${cli_fit} --bare-weight -1 frame.png)
  set_tests_properties(cli_fit_refuses_a_negative_bare_weight PROPERTIES PASS_REGULAR_EXPRESSION "--bare-weight: expects a number from 0 to 1000")
  add_test(NAME cli_fit_refuses_an_unknown_first_match COMMAND ${cli_fit} --first-match posed frame.png)
  set_tests_properties(cli_fit_refuses_an_unknown_first_match PROPERTIES PASS_REGULAR_EXPRESSION "--first-match: expects start or drawing, got 'posed'")
  add_test(NAME cli_fit_refuses_an_unknown_order COMMAND ${cli_fit} --order mst frame.png)
  set_tests_properties(cli_fit_refuses_an_unknown_order PROPERTIES PASS_REGULAR_EXPRESSION "--order: expects tree or given, got 'mst'")
  add_test(NAME cli_fit_refuses_an_unknown_option COMMAND ${cli_fit} --bare-weigth 0.5 frame.png)
  set_tests_properties(cli_fit_refuses_an_unknown_option PROPERTIES PASS_REGULAR_EXPRESSION "--bare-weigth: unknown option")
  set_tests_properties(cli_fit_accepts_every_option cli_fit_refuses_a_negative_bare_weight cli_fit_refuses_an_unknown_first_match
                       cli_fit_refuses_an_unknown_order cli_fit_refuses_an_unknown_option PROPERTIES LABELS unit)
endif()

# The corrections (--start, --only) and bad input of lpuppet fit, end to end
# on a generated character (tests/cli/fit_corrections.cmake).
if(LPUPPET_BUILD_TESTS)
  add_test(NAME cli_fit_corrections
           COMMAND ${CMAKE_COMMAND} -DLPUPPET=$<TARGET_FILE:lpuppet_cli> -DWORK=${CMAKE_CURRENT_BINARY_DIR}/cli_corrections
                   -P ${PROJECT_SOURCE_DIR}/tests/cli/fit_corrections.cmake)
  set_tests_properties(cli_fit_corrections PROPERTIES LABELS integration)
endif()

# animate, retarget and propagate end to end on a generated character, and
# their bad input (tests/cli/apps.cmake).
if(LPUPPET_BUILD_TESTS)
  add_test(NAME cli_apps
           COMMAND ${CMAKE_COMMAND} -DLPUPPET=$<TARGET_FILE:lpuppet_cli> -DWORK=${CMAKE_CURRENT_BINARY_DIR}/cli_apps
                   -P ${PROJECT_SOURCE_DIR}/tests/cli/apps.cmake)
  set_tests_properties(cli_apps PROPERTIES LABELS integration)
endif()

# Usage errors, frames that cannot be fitted and output folders that must not
# be touched (tests/cli/safety.cmake).
if(LPUPPET_BUILD_TESTS)
  add_test(NAME cli_safety
           COMMAND ${CMAKE_COMMAND} -DLPUPPET=$<TARGET_FILE:lpuppet_cli> -DWORK=${CMAKE_CURRENT_BINARY_DIR}/cli_safety
                   -P ${PROJECT_SOURCE_DIR}/tests/cli/safety.cmake)
  set_tests_properties(cli_safety PROPERTIES LABELS integration)
endif()
