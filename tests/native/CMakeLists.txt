# SPDX-License-Identifier: GPL-3.0-or-later
# One test program per stage, linked with that stage's library alone (and what it depends on).
include(GoogleTest)

function(microcap_tests name)
  cmake_parse_arguments(PARSE_ARGV 1 arg "" "" "SOURCES;LIBRARIES")
  add_executable(${name} ${arg_SOURCES})
  target_link_libraries(${name} PRIVATE ${arg_LIBRARIES} GTest::gtest_main)
  # test_support.h from here; the SIMD kernels' hooks (native/src/<stage>/*_simd.h) from src/.
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR} ${PROJECT_SOURCE_DIR}/native/src)
  target_compile_definitions(${name} PRIVATE MICROCAP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60)
endfunction()

microcap_tests(microcap_body_tests LIBRARIES microcap_body SOURCES
  body/quat_test.cpp
  body/rig_test.cpp
  body/skeleton_test.cpp
  body/dynamics_test.cpp
  body/kinematics_test.cpp
  body/jacobian_test.cpp
  body/key_reduction_test.cpp
  body/euler_test.cpp
  body/pose_map_test.cpp
  allocation_counter.cpp
)

microcap_tests(microcap_solve_tests LIBRARIES microcap_solve SOURCES
  solve/solve_test.cpp
  solve/solve_paths_test.cpp
)

microcap_tests(microcap_skin_tests LIBRARIES microcap_skin SOURCES
  skin/skinning_test.cpp
  allocation_counter.cpp
)
# skinning_test.cpp counts calls to malloc (every operator new ends there) to show that
# SkinningJob::Run() allocates nothing; the wrapper only counts and forwards.
target_link_options(microcap_skin_tests PRIVATE -Wl,--wrap=malloc)

microcap_tests(microcap_protocols_tests LIBRARIES microcap_protocols SOURCES
  protocols/xbus_test.cpp
  protocols/microcap_test.cpp
  protocols/bno08x_rvc_test.cpp
  protocols/slimevr_test.cpp
  protocols/slimevr_server_test.cpp
  protocols/hid_orientation_test.cpp
  protocols/vmc_test.cpp
)

microcap_tests(microcap_io_tests LIBRARIES microcap_io SOURCES
  io/source_test.cpp
  io/source_packets_test.cpp
  io/usb_hid_test.cpp
)

microcap_tests(microcap_take_tests LIBRARIES microcap_take PkgConfig::SQLITE3 SOURCES
  take/take_test.cpp
  take/take_writer_test.cpp
  allocation_counter.cpp
)

microcap_tests(microcap_text_tests LIBRARIES microcap_text SOURCES
  text/table_test.cpp
  allocation_counter.cpp
)
