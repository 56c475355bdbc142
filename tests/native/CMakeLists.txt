# SPDX-License-Identifier: GPL-3.0-or-later
add_executable(microcap_tests
  quat_test.cpp
  rig_test.cpp
  skeleton_test.cpp
  dynamics_test.cpp
  kinematics_test.cpp
  skinning_test.cpp
  jacobian_test.cpp
  solve_test.cpp
  source_test.cpp
  take_test.cpp
  protocols/xbus_test.cpp
  protocols/microcap_frame_test.cpp
  protocols/bno08x_rvc_test.cpp
  protocols/slimevr_test.cpp
  usb_hid_test.cpp
)
target_link_libraries(microcap_tests PRIVATE microcap_core GTest::gtest_main PkgConfig::SQLITE3)
# skinning_test.cpp counts calls to malloc (every operator new ends there) to show that
# SkinningJob::Run() allocates nothing; the wrapper only counts and forwards.
target_link_options(microcap_tests PRIVATE -Wl,--wrap=malloc)
target_compile_definitions(microcap_tests PRIVATE
  MICROCAP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
include(GoogleTest)
gtest_discover_tests(microcap_tests DISCOVERY_TIMEOUT 60)
