# SPDX-License-Identifier: GPL-3.0-or-later
# One static library per stage of the pipeline, each linking only what it needs: the compute
# stages (simd, body, solve, skin) GLM alone; protocols nothing beyond body's quaternions; io
# libusb and hidapi; take sqlite3. Public headers are include/microcap/<stage>/; src/ is the
# include root of the private ones (the SIMD kernels' hooks, which tests and benchmarks use too).
find_package(Threads REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBUSB REQUIRED IMPORTED_TARGET libusb-1.0)
pkg_check_modules(HIDAPI REQUIRED IMPORTED_TARGET hidapi-hidraw)
pkg_check_modules(SQLITE3 REQUIRED IMPORTED_TARGET GLOBAL sqlite3)  # GLOBAL: the tests make takes too

function(microcap_library name)
  add_library(${name} STATIC ${ARGN})
  target_include_directories(${name} PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                             PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
  target_compile_options(${name} PRIVATE -Wall -Wextra -Wpedantic)
endfunction()

microcap_library(microcap_simd src/simd/isa.cpp)

microcap_library(microcap_body
  src/body/quat.cpp
  src/body/rig.cpp
  src/body/skeleton.cpp
  src/body/dynamics.cpp
  src/body/kinematics.cpp
  src/body/kinematics_simd.cpp
  src/body/jacobian.cpp
  src/body/key_reduction.cpp
  src/body/euler.cpp
  src/body/pose_map.cpp
)
target_link_libraries(microcap_body PUBLIC glm::glm microcap_simd PRIVATE nlohmann_json::nlohmann_json)

microcap_library(microcap_solve
  src/solve/solve.cpp
  src/solve/solve_reference.cpp
  src/solve/solve_simd.cpp
)
target_link_libraries(microcap_solve PUBLIC microcap_body)

microcap_library(microcap_skin
  src/skin/skin_builder.cpp
  src/skin/skin_reference.cpp
  src/skin/skin_thread_pool.cpp
  src/skin/skinning_job.cpp
  src/skin/skinning_simd.cpp
)
target_link_libraries(microcap_skin PUBLIC microcap_body Threads::Threads)

microcap_library(microcap_protocols
  src/protocols/decoder.cpp
  src/protocols/registry.cpp
  src/protocols/microcap.cpp
  src/protocols/xbus.cpp
  src/protocols/bno08x_rvc.cpp
  src/protocols/slimevr.cpp
  src/protocols/hid_descriptor.cpp
  src/protocols/hid_orientation.cpp
  src/protocols/vmc.cpp
  src/protocols/pose_skeletons.cpp
)
target_link_libraries(microcap_protocols PUBLIC microcap_body)

microcap_library(microcap_io
  src/io/source_url.cpp
  src/io/transports.cpp
  src/io/usb_hid.cpp
  src/io/devices.cpp
  src/io/source.cpp
)
target_link_libraries(microcap_io PUBLIC microcap_protocols Threads::Threads
                      PRIVATE PkgConfig::LIBUSB PkgConfig::HIDAPI)

microcap_library(microcap_take src/take/take.cpp src/take/take_writer.cpp)

microcap_library(microcap_text src/text/table.cpp)
target_link_libraries(microcap_take PUBLIC microcap_protocols PRIVATE PkgConfig::SQLITE3)  # protocols: SensorSample

# `microcap record`'s loop: a Source into a take.
microcap_library(microcap_recorder src/take/recorder.cpp)
target_link_libraries(microcap_recorder PUBLIC microcap_io microcap_take)

# Every stage, for the Python module.
add_library(microcap_core INTERFACE)
target_link_libraries(microcap_core INTERFACE microcap_body microcap_solve microcap_skin
                      microcap_protocols microcap_io microcap_take microcap_recorder microcap_text)

if(MICROCAP_PYTHON)
  set(PYBIND11_FINDPYTHON ON)
  find_package(Python 3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
  find_package(pybind11 CONFIG REQUIRED)
  set(MICROCAP_PYTHON_DIR ${PROJECT_BINARY_DIR}/python CACHE PATH "Where the importable microcap package is assembled")
  pybind11_add_module(_core MODULE
    bindings/module.cpp
    bindings/bind_support.cpp
    bindings/bind_quat.cpp
    bindings/bind_body.cpp
    bindings/bind_solve.cpp
    bindings/bind_source.cpp
    bindings/bind_pose.cpp
    bindings/bind_take.cpp
    bindings/bind_record.cpp
    bindings/bind_skin.cpp
    bindings/bind_text.cpp
  )
  target_link_libraries(_core PRIVATE microcap_core)
  target_compile_options(_core PRIVATE -Wall -Wextra)
  set_target_properties(_core PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${MICROCAP_PYTHON_DIR}/microcap)
endif()
