# What the tool does with input it cannot use and with folders it must not
# touch: every refusal is one line with the file and the problem, usage errors
# exit 2 and other errors 1, nothing crashes, and no file lpuppet did not write
# is deleted or written over.
#   cmake -DLPUPPET=path/to/lpuppet -DWORK=scratch/folder -P safety.cmake
cmake_minimum_required(VERSION 3.19)

# Runs ARGN; checks the exit status, and for a failure that stderr is one line matching `pattern`.
function(expect status pattern)
  execute_process(COMMAND ${ARGN} RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
  if(NOT rc STREQUAL "${status}")
    message(FATAL_ERROR "exit status ${rc}, expected ${status}: ${ARGN}\n${out}\n${err}")
  endif()
  if(NOT status EQUAL 0)
    string(STRIP "${err}" e)
    if(NOT e MATCHES "${pattern}")
      message(FATAL_ERROR "expected an error matching '${pattern}', got: ${err}\n(${ARGN})")
    endif()
    string(REGEX MATCHALL "\n" lines "${e}")
    list(LENGTH lines n)
    if(n GREATER 0)
      message(FATAL_ERROR "the error is not one line: ${err}\n(${ARGN})")
    endif()
  elseif(NOT "${pattern}" STREQUAL "" AND NOT "${out}${err}" MATCHES "${pattern}")
    message(FATAL_ERROR "expected output matching '${pattern}', got: ${out}${err}\n(${ARGN})")
  endif()
endfunction()

function(no_leftovers dir)
  file(GLOB_RECURSE left LIST_DIRECTORIES true ${dir}/*)
  list(FILTER left INCLUDE REGEX "/[^/]*(\\.tmp|\\.old-)[^/]*$")
  if(left)
    message(FATAL_ERROR "temporary files left behind: ${left}")
  endif()
endfunction()

file(REMOVE_RECURSE ${WORK})
file(MAKE_DIRECTORY ${WORK})
set(W ${WORK})
expect(0 "" ${LPUPPET} generate --kind articulated --seed 5 --frames 2 --out ${W}/char)
set(puppet ${W}/char/puppet)
set(frame ${W}/char/frames/frame_01.png)
set(fit ${LPUPPET} fit --puppet ${puppet} --iterations 1 --quiet)

# ---- usage: exit 2, one line -----------------------------------------------------
expect(0 "^lpuppet [0-9]+\\.[0-9]+\\.[0-9]+" ${LPUPPET} --version)
execute_process(COMMAND ${LPUPPET} RESULT_VARIABLE rc ERROR_VARIABLE err OUTPUT_QUIET)
if(NOT rc EQUAL 2 OR NOT err MATCHES "usage: lpuppet COMMAND")
  message(FATAL_ERROR "lpuppet alone: exit ${rc}, expected 2 and the usage on stderr: ${err}")
endif()
expect(2 "unknown command 'fitt'" ${LPUPPET} fitt)
foreach(cmd fit check render animate retarget propagate generate demo)
  expect(2 "lpuppet ${cmd}: --no-such-option: unknown option" ${LPUPPET} ${cmd} --no-such-option)
endforeach()
expect(2 "--iterations: is given twice" ${fit} --iterations 2 --out ${W}/x ${frame})
expect(2 "--quiet: takes no value" ${LPUPPET} fit --puppet ${puppet} --out ${W}/x --quiet=1 ${frame})
expect(2 "--out: is required" ${LPUPPET} fit --puppet ${puppet} ${frame})
expect(2 "lpuppet fit: no frames given" ${fit} --out ${W}/x)
expect(2 "--order: expects tree or given" ${fit} --out ${W}/x --order mst ${frame})
expect(2 "-x: unknown option" ${fit} --out ${W}/x -x ${frame})
expect(2 "unexpected argument" ${LPUPPET} check --puppet ${puppet} extra)
# After --, a name that starts with - is a file.
expect(1 "-frame.png: file not found" ${fit} --out ${W}/x -- -frame.png)

# ---- frames that cannot be fitted: refused before anything is written --------------
# Frames are made by `lpuppet render`: a pose written by hand at a tiny size,
# and its label image (8-bit grey, no alpha) as an RGB frame.
file(READ ${W}/char/truth/poses.json truth)
string(JSON layers GET "${truth}" frames 0 layers)
file(WRITE ${W}/one.json "{\"frames\": [{\"image\": \"tiny.png\", \"layers\": ${layers}}]}")
# A hand-written pose needs only "image" and "layers".
expect(0 "rendered 1 frame\n" ${LPUPPET} render --puppet ${puppet} --pose ${W}/one.json --out ${W}/tiny --width 3 --height 3)
expect(1 "tiny.png: the frame is 3x3 px, too small to fit" ${fit} --out ${W}/x ${W}/tiny/tiny.png)
if(EXISTS ${W}/x)
  message(FATAL_ERROR "a refused fit created its output folder")
endif()
# The whole rectangle as the character, or a background colour the border does not have.
expect(0 "rendered 1 frame\n" ${LPUPPET} render --puppet ${puppet} --pose ${W}/one.json --out ${W}/grey)
expect(1 "tiny.labels.png: the character would be 100% of the frame \\(its alpha is missing or opaque\\): give the background colour \\(--background R,G,B\\) or masks \\(--masks DIR\\)"
       ${fit} --out ${W}/x ${W}/grey/tiny.labels.png)
expect(1 "almost none of its border has the background colour 255,255,255 \\(the border is mostly 0,0,0\\)"
       ${fit} --out ${W}/x --background 255,255,255 ${W}/grey/tiny.labels.png)
# Every frame is checked before the first fit: a missing last frame stops the job at once.
expect(1 "frame_77.png: file not found" ${fit} --out ${W}/x ${frame} ${W}/char/frames/frame_77.png)
if(EXISTS ${W}/x)
  message(FATAL_ERROR "a refused fit created its output folder")
endif()

# ---- output folders: never one that is, holds or lies inside the puppet --------------
file(WRITE ${puppet}/notes.txt "the artist's notes")
file(SHA256 ${puppet}/torso.png torso_before)
foreach(out ${puppet}/ ${puppet}/. ${W}/char/./puppet ${puppet}/sub ${W}/char)
  expect(1 "(is|holds|is inside) the puppet folder" ${fit} --out ${out} ${frame})
endforeach()
file(CREATE_LINK ${puppet} ${W}/link SYMBOLIC)
expect(1 "is the puppet folder" ${fit} --out ${W}/link ${frame})
file(SHA256 ${puppet}/torso.png torso_after)
if(NOT EXISTS ${puppet}/notes.txt OR NOT torso_before STREQUAL torso_after)
  message(FATAL_ERROR "a refused fit changed the puppet folder")
endif()
expect(1 "is the puppet folder" ${LPUPPET} animate --puppet ${puppet} --poses ${W}/one.json --out ${puppet}/)
expect(1 "is the puppet folder" ${LPUPPET} render --puppet ${puppet} --pose ${W}/one.json --out ${puppet}/)

# A non-empty folder that is not an earlier output is refused; an earlier
# output is written again, and a file the user put there is kept.
file(WRITE ${W}/mine/readme.txt "mine")
expect(1 "mine: is a non-empty folder that is not an earlier lpuppet output" ${fit} --out ${W}/mine ${frame})
expect(0 "" ${fit} --out ${W}/fitted ${frame})
foreach(f poses.json frame_01.labels.png frame_01.labels.preview.png frame_01.warped.png frame_01.overlay.png
          puppet/puppet.json .lpuppet-output)
  if(NOT EXISTS ${W}/fitted/${f})
    message(FATAL_ERROR "fit did not write ${f}")
  endif()
endforeach()
file(WRITE ${W}/fitted/notes.txt "kept")
expect(0 "" ${fit} --out ${W}/fitted ${frame})
file(READ ${W}/fitted/notes.txt kept)
if(NOT kept STREQUAL "kept")
  message(FATAL_ERROR "fit wrote over the user's file")
endif()
# A file of the user's under a name fit writes, or in the puppet/ it replaces: refused.
file(WRITE ${W}/fitted/puppet/mine.txt "x")
expect(1 "holds puppet/mine.txt, which lpuppet did not write" ${fit} --out ${W}/fitted ${frame})
file(REMOVE ${W}/fitted/puppet/mine.txt)
expect(0 "check.png" ${LPUPPET} check --puppet ${W}/fitted/puppet)  # lpuppet's own picture may stay
expect(0 "" ${fit} --out ${W}/fitted ${frame})
file(REMOVE ${W}/fitted/.lpuppet-output)
expect(1 "is a non-empty folder that is not an earlier lpuppet output" ${fit} --out ${W}/fitted ${frame})

# An earlier output of animate/render is replaced whole only when it holds nothing else.
expect(0 "" ${LPUPPET} render --puppet ${puppet} --pose ${W}/one.json --out ${W}/rendered)
expect(0 "" ${LPUPPET} render --puppet ${puppet} --pose ${W}/one.json --out ${W}/rendered)
# The folder named with a trailing separator is the same folder, replaced as well.
expect(0 "rendered 1 frame\n" ${LPUPPET} render --puppet ${puppet} --pose ${W}/one.json --out ${W}/rendered/)
expect(0 "rendered 1 frame\n" ${LPUPPET} render --puppet ${puppet} --pose ${W}/one.json --out ${W}/./rendered/)
if(NOT EXISTS ${W}/rendered/tiny.png OR NOT EXISTS ${W}/rendered/.lpuppet-output)
  message(FATAL_ERROR "render --out DIR/ lost its output")
endif()
file(WRITE ${W}/rendered/keep.txt "mine")
expect(1 "holds keep.txt, which lpuppet did not write" ${LPUPPET} render --puppet ${puppet} --pose ${W}/one.json --out ${W}/rendered)

# ---- filesystem errors: one line, nothing left behind ---------------------------
file(MAKE_DIRECTORY ${W}/exists)
expect(1 "exists: cannot write \\(a folder of that name exists\\)" ${LPUPPET} check --puppet ${puppet} --out ${W}/exists)
file(WRITE ${W}/afile "")
expect(1 "afile" ${LPUPPET} render --puppet ${puppet} --pose ${W}/one.json --out ${W}/afile/sub)
no_leftovers(${W})

message(STATUS "safety: usage errors exit 2, unfit frames refused, folders protected, errors one line")
