# Writes the engine's version file at build time, so that every output names the revision the
# binary was built from, not the one the build directory was configured at: the short git
# revision, with "-dirty" when tracked files differ from it ("unknown" outside a git checkout).
# The file is rewritten only when its text changes, so an unchanged revision recompiles nothing.
#   cmake -DSOURCE_DIR=<repo> -DINPUT=<version.cpp.in> -DOUTPUT=<version.cpp>
#         -DPROJECT_VERSION=<x.y.z> -P RubbleVersion.cmake
execute_process(COMMAND git rev-parse --short=12 HEAD
                WORKING_DIRECTORY ${SOURCE_DIR}
                OUTPUT_VARIABLE RUBBLE_GIT_REVISION OUTPUT_STRIP_TRAILING_WHITESPACE
                RESULT_VARIABLE rev_status ERROR_QUIET)
if(NOT rev_status EQUAL 0 OR NOT RUBBLE_GIT_REVISION)
  set(RUBBLE_GIT_REVISION "unknown")
else()
  execute_process(COMMAND git status --porcelain --untracked-files=no
                  WORKING_DIRECTORY ${SOURCE_DIR}
                  OUTPUT_VARIABLE changes OUTPUT_STRIP_TRAILING_WHITESPACE
                  RESULT_VARIABLE status_status ERROR_QUIET)
  if(status_status EQUAL 0 AND NOT changes STREQUAL "")
    string(APPEND RUBBLE_GIT_REVISION "-dirty")
  endif()
endif()
configure_file(${INPUT} ${OUTPUT}.new @ONLY)
file(COPY_FILE ${OUTPUT}.new ${OUTPUT} ONLY_IF_DIFFERENT)
file(REMOVE ${OUTPUT}.new)
