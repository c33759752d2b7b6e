# An outside project using the installed runtime through its CMake package (test deploy.consumer,
# run by run_consumer_test.sh). C only: dvo::dvo_static brings the C++ runtime it needs itself.
#   cmake -S tests/consumer -B /tmp/consumer -DCMAKE_PREFIX_PATH=<install prefix>
cmake_minimum_required(VERSION 3.16)
project(dvo_consumer C)

find_package(dvo 0.3 REQUIRED)

add_executable(consumer_shared consumer.c)   # libdvo.so
target_link_libraries(consumer_shared PRIVATE dvo::dvo m)
add_executable(consumer_static consumer.c)   # libdvo.a
target_link_libraries(consumer_static PRIVATE dvo::dvo_static m)
set_target_properties(consumer_shared consumer_static PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
