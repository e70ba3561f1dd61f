cmake_minimum_required(VERSION 3.25)
# C is enabled for the C files idlc generates from protos/*.idl (Cyclone DDS).
project(zerog VERSION 0.1 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
# Built where it runs (the Makefile builds on the machine that trains), so use its vector units.
option(ZEROG_NATIVE "Compile for this machine's CPU (-march=native)" ON)
if(ZEROG_NATIVE)
  add_compile_options(-march=native)
endif()
# GCC 12 reports Eigen's AVX intrinsics (_mm256_undefined_pd) as maybe-uninitialized: noise, not our code.
add_compile_options(-Wall -Wextra -Wno-unused-parameter -Wno-maybe-uninitialized)
# make test-sanitize (build-sanitize): every target with AddressSanitizer and UndefinedBehaviorSanitizer; any
# undefined behaviour aborts. make fuzz (build-fuzz, clang): the same plus libFuzzer's coverage, and tests/fuzz.
option(ZEROG_SANITIZE "Build with -fsanitize=address,undefined" OFF)
option(ZEROG_FUZZ "Build the libFuzzer targets in tests/fuzz (clang; implies ZEROG_SANITIZE)" OFF)
if(ZEROG_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "ZEROG_FUZZ needs clang (libFuzzer): configure with CC=clang CXX=clang++")
  endif()
  set(ZEROG_SANITIZE ON)
  # -Wno-maybe-uninitialized above is GCC's.
  add_compile_options(-fsanitize=fuzzer-no-link -Wno-unknown-warning-option)
endif()
if(ZEROG_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
  # GCC 12.2 miscompiles a loop of ours when -fsanitize=shift and -fsanitize=bounds instrument it together
  # (tests/sanitize/gcc12_ubsan_shift_bounds_repro.cpp): where the reproducer fails, keep bounds, drop shift.
  if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
    try_run(ZEROG_UBSAN_RUN ZEROG_UBSAN_COMPILED ${CMAKE_BINARY_DIR}/ubsan-check
            ${CMAKE_SOURCE_DIR}/tests/sanitize/gcc12_ubsan_shift_bounds_repro.cpp
            COMPILE_DEFINITIONS -O1 -fsanitize=address,undefined -fno-sanitize-recover=undefined
            LINK_OPTIONS -fsanitize=address,undefined RUN_OUTPUT_VARIABLE ZEROG_UBSAN_OUTPUT)
    if(ZEROG_UBSAN_COMPILED AND NOT ZEROG_UBSAN_RUN EQUAL 0)
      message(STATUS "This GCC miscompiles tests/sanitize/gcc12_ubsan_shift_bounds_repro.cpp under "
                     "-fsanitize=shift,bounds: building with -fno-sanitize=shift")
      add_compile_options(-fno-sanitize=shift)
    endif()
  endif()
endif()

# GCC 12.2 at -O2 miscompiles a bit-counting loop (tests/sanitize/gcc12_vrp_repro.cpp): run the reproducer with
# this build's flags, and where it counts wrong turn off the pass that does it (value range propagation).
string(TOUPPER "${CMAKE_BUILD_TYPE}" ZEROG_BUILD_TYPE_UPPER)
separate_arguments(ZEROG_VRP_FLAGS UNIX_COMMAND "${CMAKE_CXX_FLAGS} ${CMAKE_CXX_FLAGS_${ZEROG_BUILD_TYPE_UPPER}}")
try_run(ZEROG_VRP_RUN ZEROG_VRP_COMPILED ${CMAKE_BINARY_DIR}/vrp-check ${CMAKE_SOURCE_DIR}/tests/sanitize/gcc12_vrp_repro.cpp
        COMPILE_DEFINITIONS ${ZEROG_VRP_FLAGS} RUN_OUTPUT_VARIABLE ZEROG_VRP_OUTPUT)
if(ZEROG_VRP_COMPILED AND NOT ZEROG_VRP_RUN EQUAL 0 AND CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  string(STRIP "${ZEROG_VRP_OUTPUT}" ZEROG_VRP_OUTPUT)
  message(STATUS "This GCC miscompiles tests/sanitize/gcc12_vrp_repro.cpp at these flags (${ZEROG_VRP_OUTPUT}): "
                 "building with -fno-tree-vrp")
  add_compile_options(-fno-tree-vrp)
endif()

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(Protobuf REQUIRED)
find_package(Threads REQUIRED)
find_package(GTest REQUIRED)
find_package(benchmark REQUIRED)
# System identification (common/sysid/system_id.cpp) fits the platform model with Ceres.
find_package(Ceres REQUIRED)
# ZeroMQ between the learner and the rollout workers (cppzmq is header-only over libzmq).
find_package(PkgConfig REQUIRED)
pkg_check_modules(ZMQ REQUIRED IMPORTED_TARGET libzmq)
# Cyclone DDS (C API) between the ground and the platform; OpenSSL for the policy's SHA-256.
find_package(CycloneDDS REQUIRED)
find_package(OpenSSL REQUIRED)

# protos/: every wire and file format.
file(GLOB ZEROG_PROTOS CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/protos/*.proto)
set(ZEROG_PROTO_OUT ${CMAKE_BINARY_DIR}/protos)
file(MAKE_DIRECTORY ${ZEROG_PROTO_OUT})
set(ZEROG_PROTO_SRC)
foreach(proto ${ZEROG_PROTOS})
  get_filename_component(stem ${proto} NAME_WE)
  add_custom_command(
    OUTPUT ${ZEROG_PROTO_OUT}/${stem}.pb.cc ${ZEROG_PROTO_OUT}/${stem}.pb.h
    COMMAND protobuf::protoc --cpp_out=${ZEROG_PROTO_OUT} -I ${CMAKE_SOURCE_DIR}/protos ${proto}
    DEPENDS ${proto} protobuf::protoc
    COMMENT "protoc ${stem}.proto")
  list(APPEND ZEROG_PROTO_SRC ${ZEROG_PROTO_OUT}/${stem}.pb.cc)
endforeach()
add_library(zerog_protos STATIC ${ZEROG_PROTO_SRC})
target_include_directories(zerog_protos PUBLIC ${CMAKE_BINARY_DIR}/protos)
target_link_libraries(zerog_protos PUBLIC protobuf::libprotobuf)

# ONNX's own onnx.proto (Debian's libonnx-dev), compiled here: zerog export writes its ModelProto with it.
set(ZEROG_ONNX_PROTO /usr/include/onnx/onnx.proto)
if(NOT EXISTS ${ZEROG_ONNX_PROTO})
  message(FATAL_ERROR "${ZEROG_ONNX_PROTO} not found: install libonnx-dev (deploy/install-deps.sh does)")
endif()
set(ZEROG_ONNX_OUT ${CMAKE_BINARY_DIR}/onnx_proto)
file(MAKE_DIRECTORY ${ZEROG_ONNX_OUT})
add_custom_command(
  OUTPUT ${ZEROG_ONNX_OUT}/onnx/onnx.pb.cc ${ZEROG_ONNX_OUT}/onnx/onnx.pb.h
  COMMAND protobuf::protoc --cpp_out=${ZEROG_ONNX_OUT} -I /usr/include ${ZEROG_ONNX_PROTO}
  DEPENDS ${ZEROG_ONNX_PROTO} protobuf::protoc
  COMMENT "protoc onnx/onnx.proto")
add_library(zerog_onnx_proto STATIC ${ZEROG_ONNX_OUT}/onnx/onnx.pb.cc)
# Before /usr/include, which holds Debian's own onnx headers (built for ONNX_ML).
target_include_directories(zerog_onnx_proto BEFORE PUBLIC ${ZEROG_ONNX_OUT})
target_link_libraries(zerog_onnx_proto PUBLIC protobuf::libprotobuf)

# common/: the simulation core every other room builds on (common/sysid/'s excitation and calibration included:
# the flight software flies the excitation).
file(GLOB ZEROG_COMMON_SRC CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/common/*.cpp
     ${CMAKE_SOURCE_DIR}/common/sysid/excitation.cpp ${CMAKE_SOURCE_DIR}/common/sysid/calibration.cpp)
add_library(zerog_common STATIC ${ZEROG_COMMON_SRC})
target_include_directories(zerog_common PUBLIC ${CMAKE_SOURCE_DIR})
target_link_libraries(zerog_common PUBLIC zerog_protos Eigen3::Eigen Threads::Threads)

# common/sysid/: system identification's fit of the platform model to recorded motion (Ceres).
add_library(zerog_sysid STATIC ${CMAKE_SOURCE_DIR}/common/sysid/system_id.cpp)
target_link_libraries(zerog_sysid PUBLIC zerog_common Ceres::ceres)

# worker/: the rollout worker and its ZeroMQ client; zerog-worker, the process.
file(GLOB ZEROG_WORKER_SRC CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/worker/*.cpp)
list(FILTER ZEROG_WORKER_SRC EXCLUDE REGEX "_main\\.cpp$")
add_library(zerog_worker STATIC ${ZEROG_WORKER_SRC})
target_link_libraries(zerog_worker PUBLIC zerog_common PkgConfig::ZMQ)
add_executable(zerog-worker ${CMAKE_SOURCE_DIR}/worker/worker_main.cpp)
target_link_libraries(zerog-worker PRIVATE zerog_worker)

# deploy/edge/: the flight software (protos/*.idl compiled by idlc into C). It needs common/, protos/ and DDS
# only: no learner, Ceres or ZeroMQ on the platform.
file(GLOB ZEROG_IDL CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/protos/*.idl)
idlc_generate(TARGET zerog_idl FILES ${ZEROG_IDL})
file(GLOB ZEROG_EDGE_SRC CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/deploy/edge/*.cpp)
list(FILTER ZEROG_EDGE_SRC EXCLUDE REGEX "_main\\.cpp$")
add_library(zerog_edge STATIC ${ZEROG_EDGE_SRC})
# The generated edge_topics.c is compiled into zerog_edge only; users get its header through zerog_edge.
target_link_libraries(zerog_edge PUBLIC zerog_common CycloneDDS::ddsc OpenSSL::Crypto PRIVATE zerog_idl)
target_include_directories(zerog_edge PUBLIC ${CMAKE_CURRENT_BINARY_DIR})
add_executable(zerog-edge ${CMAKE_SOURCE_DIR}/deploy/edge/edge_main.cpp)
target_link_libraries(zerog-edge PRIVATE zerog_edge)

# deploy/ground/: the ground side of the policy topic (zerog push, and training runs that publish their policy).
add_library(zerog_ground STATIC ${CMAKE_SOURCE_DIR}/deploy/ground/policy_push.cpp)
target_link_libraries(zerog_ground PUBLIC zerog_edge)

# learner/: PPO, the learner's ZeroMQ side, the training session and its loop; zerog-learner, the process.
file(GLOB ZEROG_LEARNER_SRC CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/learner/*.cpp)
list(FILTER ZEROG_LEARNER_SRC EXCLUDE REGEX "_main\\.cpp$")
add_library(zerog_learner STATIC ${ZEROG_LEARNER_SRC})
target_link_libraries(zerog_learner PUBLIC zerog_common zerog_worker PkgConfig::ZMQ)
add_executable(zerog-learner ${CMAKE_SOURCE_DIR}/learner/learner_main.cpp)
# zerog_ground for --publish-domain: the learner may hand its final policy to the platform.
target_link_libraries(zerog-learner PRIVATE zerog_learner zerog_ground)

# deploy/platform_sim/: the platform and motion capture as a DDS peer of the flight software, for tests and
# hardware-in-the-loop runs without the platform.
file(GLOB ZEROG_PLATFORM_SIM_SRC CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/deploy/platform_sim/*.cpp)
list(FILTER ZEROG_PLATFORM_SIM_SRC EXCLUDE REGEX "_main\\.cpp$")
add_library(zerog_platform_sim STATIC ${ZEROG_PLATFORM_SIM_SRC})
target_link_libraries(zerog_platform_sim PUBLIC zerog_edge)
add_executable(zerog-platform-sim ${CMAKE_SOURCE_DIR}/deploy/platform_sim/platform_sim_main.cpp)
target_link_libraries(zerog-platform-sim PRIVATE zerog_platform_sim)

# deploy/cli/: the zerog command, a thin layer over the libraries.
file(GLOB ZEROG_CLI_SRC CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/deploy/cli/*.cpp)
list(FILTER ZEROG_CLI_SRC EXCLUDE REGEX "/main\\.cpp$")
add_library(zerog_cli STATIC ${ZEROG_CLI_SRC})
target_link_libraries(zerog_cli PUBLIC zerog_learner zerog_sysid zerog_ground PRIVATE zerog_onnx_proto)
add_executable(zerog ${CMAKE_SOURCE_DIR}/deploy/cli/main.cpp)
target_link_libraries(zerog PRIVATE zerog_cli)
add_dependencies(zerog zerog-learner zerog-worker zerog-edge zerog-platform-sim)

set(ZEROG_LIBRARIES zerog_common zerog_sysid zerog_worker zerog_edge zerog_ground zerog_learner zerog_platform_sim
    zerog_cli)

# tests/: GoogleTest, one binary, every test registered with ctest.
enable_testing()
file(GLOB ZEROG_TEST_SRC CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/tests/*_test.cpp)
add_executable(zerog-tests ${ZEROG_TEST_SRC})
target_link_libraries(zerog-tests PRIVATE ${ZEROG_LIBRARIES} GTest::gtest GTest::gtest_main)
target_compile_definitions(zerog-tests PRIVATE
  ZEROG_SOURCE_DIR="${CMAKE_SOURCE_DIR}" ZEROG_CLI="$<TARGET_FILE:zerog>"
  ZEROG_LEARNER_BIN="$<TARGET_FILE:zerog-learner>" ZEROG_WORKER_BIN="$<TARGET_FILE:zerog-worker>"
  ZEROG_EDGE_BIN="$<TARGET_FILE:zerog-edge>" ZEROG_PLATFORM_SIM_BIN="$<TARGET_FILE:zerog-platform-sim>"
  ZEROG_TEST_CACHE_DIR="${CMAKE_BINARY_DIR}/test-cache" ZEROG_LIBRARY_GRAPH="${CMAKE_BINARY_DIR}/library_graph.txt")
add_dependencies(zerog-tests zerog zerog-learner zerog-worker zerog-edge zerog-platform-sim)
include(GoogleTest)
gtest_discover_tests(zerog-tests DISCOVERY_TIMEOUT 60)

# The learner's passes as a machine without AVX-512 runs them: their own copy of the kernels, built without it.
add_executable(zerog-tests-portable ${CMAKE_SOURCE_DIR}/tests/portable/dense_portable_test.cpp
  ${CMAKE_SOURCE_DIR}/learner/dense.cpp ${CMAKE_SOURCE_DIR}/learner/mlp_pass.cpp ${CMAKE_SOURCE_DIR}/learner/mlp.cpp)
target_include_directories(zerog-tests-portable PRIVATE ${CMAKE_SOURCE_DIR})
target_compile_options(zerog-tests-portable PRIVATE -mno-avx512f)
target_link_libraries(zerog-tests-portable PRIVATE Eigen3::Eigen GTest::gtest GTest::gtest_main)
gtest_discover_tests(zerog-tests-portable DISCOVERY_TIMEOUT 60)

# Benchmarks (make bench): speed lives here, not in tests.
file(GLOB ZEROG_BENCH_SRC CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/tests/bench/*.cpp)
add_executable(zerog-bench ${ZEROG_BENCH_SRC})
target_link_libraries(zerog-bench PRIVATE ${ZEROG_LIBRARIES} benchmark::benchmark benchmark::benchmark_main)
target_compile_definitions(zerog-bench PRIVATE ZEROG_SOURCE_DIR="${CMAKE_SOURCE_DIR}"
  ZEROG_EDGE_BIN="$<TARGET_FILE:zerog-edge>" ZEROG_WORKER_BIN="$<TARGET_FILE:zerog-worker>")
add_dependencies(zerog-bench zerog-edge zerog-worker)

# libFuzzer targets (make fuzz): one per parser that meets outside input, seeds in tests/fuzz/corpus/<target>.
if(ZEROG_FUZZ)
  file(GLOB ZEROG_FUZZ_SRC CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/tests/fuzz/*_fuzz.cpp)
  set(ZEROG_FUZZ_TARGETS)
  foreach(src ${ZEROG_FUZZ_SRC})
    get_filename_component(stem ${src} NAME_WE)
    add_executable(${stem} ${src})
    target_link_options(${stem} PRIVATE -fsanitize=fuzzer)
    target_link_libraries(${stem} PRIVATE ${ZEROG_LIBRARIES})
    target_compile_definitions(${stem} PRIVATE ZEROG_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
    list(APPEND ZEROG_FUZZ_TARGETS ${stem})
  endforeach()
  # Writes the serialized protobuf seeds into tests/fuzz/corpus (run by hand when a message changes).
  add_executable(zerog-fuzz-seeds ${CMAKE_SOURCE_DIR}/tests/fuzz/make_seeds.cpp)
  target_link_libraries(zerog-fuzz-seeds PRIVATE ${ZEROG_LIBRARIES})
  target_compile_definitions(zerog-fuzz-seeds PRIVATE ZEROG_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
  add_custom_target(zerog-fuzz DEPENDS ${ZEROG_FUZZ_TARGETS})
endif()

# The libraries and what each links directly (LINK_LIBRARIES), for the test that keeps the graph acyclic
# (LibraryGraph.HasNoCycle): one "target: dependency;dependency" line each.
get_property(ZEROG_TARGETS DIRECTORY PROPERTY BUILDSYSTEM_TARGETS)
set(ZEROG_LIBRARY_GRAPH "")
foreach(target ${ZEROG_TARGETS})
  get_target_property(type ${target} TYPE)
  if(type STREQUAL "STATIC_LIBRARY" OR type STREQUAL "SHARED_LIBRARY" OR type STREQUAL "OBJECT_LIBRARY")
    get_target_property(deps ${target} LINK_LIBRARIES)
    if(NOT deps)
      set(deps "")
    endif()
    string(APPEND ZEROG_LIBRARY_GRAPH "${target}: ${deps}\n")
  endif()
endforeach()
file(WRITE ${CMAKE_BINARY_DIR}/library_graph.txt "${ZEROG_LIBRARY_GRAPH}")
