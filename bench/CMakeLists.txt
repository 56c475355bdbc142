# SPDX-License-Identifier: GPL-3.0-or-later
add_executable(bench_fk bench_fk.cpp)
target_link_libraries(bench_fk PRIVATE microcap_core benchmark::benchmark)
target_compile_definitions(bench_fk PRIVATE MICROCAP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

add_executable(bench_decode bench_decode.cpp)
target_link_libraries(bench_decode PRIVATE microcap_core benchmark::benchmark)

add_executable(bench_udp bench_udp.cpp)
target_link_libraries(bench_udp PRIVATE microcap_core)

add_executable(bench_solve bench_solve.cpp)
target_link_libraries(bench_solve PRIVATE microcap_core benchmark::benchmark)
target_compile_definitions(bench_solve PRIVATE MICROCAP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

add_executable(bench_skinning bench_skinning.cpp)
target_link_libraries(bench_skinning PRIVATE microcap_core benchmark::benchmark)
target_compile_definitions(bench_skinning PRIVATE MICROCAP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
