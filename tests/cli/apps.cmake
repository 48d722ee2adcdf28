# lpuppet animate, retarget and propagate end to end on a generated character
# (fitted with a few iterations): each writes what its --help says; bad input
# (missing or malformed poses, map, timing and edit files, an edit PNG of the
# wrong size, a frame with no entry in the fit) is refused with one line naming
# the file, a non-zero exit, and nothing written: a fresh OUT is not created,
# an earlier OUT is left as it was.
#   cmake -DLPUPPET=path/to/lpuppet -DWORK=scratch/folder -P apps.cmake
cmake_minimum_required(VERSION 3.19)

function(run expect_ok)
  execute_process(COMMAND ${ARGN} RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
  set(last_error "${err}" PARENT_SCOPE)
  if(expect_ok AND NOT rc EQUAL 0)
    message(FATAL_ERROR "failed (${rc}): ${ARGN}\n${out}\n${err}")
  elseif(NOT expect_ok AND rc EQUAL 0)
    message(FATAL_ERROR "accepted, should have been refused: ${ARGN}\n${out}\n${err}")
  endif()
endfunction()

# Refused with one line matching `pattern`, and `folder` not created.
function(refused pattern folder)
  run(FALSE ${ARGN})
  if(NOT last_error MATCHES "${pattern}")
    message(FATAL_ERROR "expected an error matching '${pattern}', got: ${last_error}\n(${ARGN})")
  endif()
  string(STRIP "${last_error}" e)
  string(REGEX MATCHALL "\n" lines "${e}")
  list(LENGTH lines n)
  if(n GREATER 0)
    message(FATAL_ERROR "the error is not one line: ${last_error}")
  endif()
  if(EXISTS ${folder})
    message(FATAL_ERROR "${folder} was written by a refused run: ${ARGN}")
  endif()
  get_filename_component(parent ${folder} DIRECTORY)
  file(GLOB leftovers ${parent}/.*tmp*)
  if(leftovers)
    message(FATAL_ERROR "temporary files left behind: ${leftovers}")
  endif()
endfunction()

function(expect_files dir)
  foreach(f IN LISTS ARGN)
    if(NOT EXISTS ${dir}/${f})
      message(FATAL_ERROR "${dir}/${f} is missing")
    endif()
  endforeach()
endfunction()

file(REMOVE_RECURSE ${WORK})
file(MAKE_DIRECTORY ${WORK})
set(W ${WORK})
run(TRUE ${LPUPPET} generate --kind articulated --seed 3 --frames 3 --out ${W}/char)
set(frames ${W}/char/frames/frame_00.png ${W}/char/frames/frame_01.png ${W}/char/frames/frame_02.png)
run(TRUE ${LPUPPET} fit --puppet ${W}/char/puppet --out ${W}/fit --iterations 2 --quiet ${frames})
set(puppet ${W}/char/puppet)
set(poses ${W}/fit/poses.json)

# ---- animate -------------------------------------------------------------------
file(WRITE ${W}/timing.json [=[{"default": {"easing": "ease-in-out"}, "keys": {"frame_01": {"hold": 3}}}]=])
run(TRUE ${LPUPPET} animate --puppet ${puppet} --poses ${poses} --out ${W}/anim --inbetweens 2 --timing ${W}/timing.json --quiet)
expect_files(${W}/anim frame_00.png frame_00+01.png frame_00+02.png frame_01.png frame_01+02.png frame_02.png
             poses.json animation.gif animation.mp4 sheet.png)
file(READ ${W}/anim/poses.json before)

set(new ${W}/new_anim)
refused("no_poses.json: file not found" ${new} ${LPUPPET} animate --puppet ${puppet} --poses ${W}/no_poses.json --out ${new})
file(WRITE ${W}/broken.json "{\"frames\": [")
refused("broken.json: invalid JSON" ${new} ${LPUPPET} animate --puppet ${puppet} --poses ${W}/broken.json --out ${new})
file(WRITE ${W}/alien.json [=[{"frames": [{"image": "a.png", "scale": 1, "layers": {"tentacle": [[0, 0, 0]]}}]}]=])
refused("alien.json: .*unknown layer 'tentacle'" ${new} ${LPUPPET} animate --puppet ${puppet} --poses ${W}/alien.json --out ${new})
file(WRITE ${W}/bad_timing.json [=[{"keys": {"frame_07": {"hold": 2}}}]=])
refused("bad_timing.json: keys: 'frame_07': no key of that name" ${new}
        ${LPUPPET} animate --puppet ${puppet} --poses ${poses} --out ${new} --timing ${W}/bad_timing.json)
file(WRITE ${W}/bad_easing.json [=[{"default": {"easing": "wobbly"}}]=])
refused("bad_easing.json: default: field \"easing\": unknown easing 'wobbly'" ${new}
        ${LPUPPET} animate --puppet ${puppet} --poses ${poses} --out ${new} --timing ${W}/bad_easing.json)
refused("no_timing.json: file not found" ${new} ${LPUPPET} animate --puppet ${puppet} --poses ${poses} --out ${new} --timing ${W}/no_timing.json)
refused("--curve: unknown curve 'bendy'" ${new} ${LPUPPET} animate --puppet ${puppet} --poses ${poses} --out ${new} --curve bendy)
refused("--fps: expects a number from 0.1 to 240" ${new} ${LPUPPET} animate --puppet ${puppet} --poses ${poses} --out ${new} --fps 0)
# A failed run into an earlier animation leaves it as it was; a folder of something else is not replaced.
run(FALSE ${LPUPPET} animate --puppet ${puppet} --poses ${W}/broken.json --out ${W}/anim)
file(READ ${W}/anim/poses.json after)
if(NOT before STREQUAL after)
  message(FATAL_ERROR "a refused run changed ${W}/anim")
endif()
refused("fit: is an output of lpuppet fit, not of lpuppet animate" ${W}/none
        ${LPUPPET} animate --puppet ${puppet} --poses ${poses} --out ${W}/fit)

# ---- retarget ------------------------------------------------------------------
run(TRUE ${LPUPPET} generate --kind articulated --seed 8 --frames 1 --out ${W}/other)
file(WRITE ${W}/map.json [=[{"layers": {"torso": "torso", "head": "head", "arm_l": "upper_arm_l", "arm_r": "upper_arm_r",
                                      "leg_l": "leg_l", "leg_r": "leg_r"}}]=])
run(TRUE ${LPUPPET} retarget --from ${poses} --source ${puppet} --target ${W}/other/puppet --map ${W}/map.json
    --out ${W}/moved --inbetweens 1 --quiet)
expect_files(${W}/moved frame_00.png frame_00+01.png frame_02.png poses.json animation.gif animation.mp4 sheet.png)
set(new ${W}/new_moved)
set(rt ${LPUPPET} retarget --from ${poses} --source ${puppet} --target ${W}/other/puppet --out ${new})
refused("no_map.json: file not found" ${new} ${rt} --map ${W}/no_map.json)
file(WRITE ${W}/map_layer.json [=[{"layers": {"torso": "torso", "arm_l": "arm_l"}}]=])
refused("map_layer.json: layers: 'arm_l': no layer 'arm_l' in the target puppet" ${new} ${rt} --map ${W}/map_layer.json)
file(WRITE ${W}/map_handle.json [=[{"handles": [["torso", 2, "torso", 0]]}]=])
refused("map_handle.json: handles\\[0\\]: no handle 2 in source layer 'torso'" ${new} ${rt} --map ${W}/map_handle.json)
file(WRITE ${W}/map_broken.json [[{"layers": {"torso": ]])
refused("map_broken.json: invalid JSON" ${new} ${rt} --map ${W}/map_broken.json)
refused("no_poses.json: file not found" ${new}
        ${LPUPPET} retarget --from ${W}/no_poses.json --source ${puppet} --target ${W}/other/puppet --out ${new})

# ---- propagate -----------------------------------------------------------------
# The edit: arm_l's own PNG (the same drawing: the frames come back but for the fill).
set(edit ${puppet}/arm_l.png)
run(TRUE ${LPUPPET} propagate --fitted ${W}/fit --edit arm_l=${edit} --out ${W}/edited --quiet ${frames})
expect_files(${W}/edited frame_00.png frame_01.png frame_02.png edits.txt)
set(new ${W}/new_edited)
set(pr ${LPUPPET} propagate --fitted ${W}/fit --out ${new})
refused("missing.png: file not found" ${new} ${pr} --edit arm_l=${W}/missing.png ${frames})
file(WRITE ${W}/not_a.png "text")
refused("not_a.png: not an image" ${new} ${pr} --edit arm_l=${W}/not_a.png ${frames})
run(TRUE ${LPUPPET} generate --kind articulated --seed 3 --frames 1 --width 150 --height 200 --out ${W}/small)
refused("small/puppet/arm_l.png: is 150x200; the layers of .* are 300x400" ${new} ${pr} --edit arm_l=${W}/small/puppet/arm_l.png ${frames})
refused("--edit: no layer 'wing' in" ${new} ${pr} --edit wing=${edit} ${frames})
refused("--edit: expects LAYER=NEW.png" ${new} ${pr} --edit ${edit} ${frames})
refused("--edit: is required" ${new} ${pr} ${frames})
file(COPY_FILE ${W}/other/frames/frame_00.png ${W}/stranger.png)
refused("stranger.png: has no entry in .*fit/poses.json" ${new} ${pr} --edit arm_l=${edit} ${W}/stranger.png)
file(COPY ${W}/fit/ DESTINATION ${W}/fit_nolabels)
file(REMOVE ${W}/fit_nolabels/frame_01.labels.png)
refused("fit_nolabels/frame_01.labels.png: not found" ${new}
        ${LPUPPET} propagate --fitted ${W}/fit_nolabels --edit arm_l=${edit} --out ${new} ${frames})
file(COPY ${W}/fit/ DESTINATION ${W}/fit_broken)
file(WRITE ${W}/fit_broken/poses.json "{\"frames\": 3}")
refused("fit_broken/poses.json: field \"frames\" must be an array" ${new}
        ${LPUPPET} propagate --fitted ${W}/fit_broken --edit arm_l=${edit} --out ${new} ${frames})
file(COPY ${W}/fit/ DESTINATION ${W}/fit_small_labels)
file(COPY ${W}/small/truth/frame_00.labels.png DESTINATION ${W}/fit_small_labels)
refused("fit_small_labels/frame_00.labels.png: is 150x200, the frame .* is 300x400" ${new}
        ${LPUPPET} propagate --fitted ${W}/fit_small_labels --edit arm_l=${edit} --out ${new} ${frames})
message(STATUS "lpuppet animate, retarget and propagate: outputs and bad input as documented")
