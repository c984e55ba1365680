# A C++ pliant stage: `make` builds build/libwrench_gain_cpp.so (pliant finds it with
# PLIANT_PLUGIN_DIR=build), `make test` builds and runs its tests. Needs a C++17 compiler
# (g++ or clang++) and make; PLIANT_INCLUDE is the SDK's include folder (pliant.h, pliant.hpp).
CXX ?= c++
PLIANT_INCLUDE ?= ../../../core/sdk/include
CXXFLAGS ?= -O2
CXXFLAGS += -std=c++17 -fPIC -Wall -Wextra -Werror -I$(PLIANT_INCLUDE)
OUT ?= build
HEADERS = $(PLIANT_INCLUDE)/pliant.h $(PLIANT_INCLUDE)/pliant.hpp

all: $(OUT)/libwrench_gain_cpp.so

$(OUT)/libwrench_gain_cpp.so: wrench_gain.cpp $(HEADERS)
	mkdir -p $(OUT)
	$(CXX) $(CXXFLAGS) -fvisibility=hidden -shared -o $@ wrench_gain.cpp

$(OUT)/test_wrench_gain: test_wrench_gain.cpp wrench_gain.cpp $(HEADERS) $(PLIANT_INCLUDE)/pliant_testing.hpp
	mkdir -p $(OUT)
	$(CXX) $(CXXFLAGS) -UNDEBUG -o $@ test_wrench_gain.cpp

test: $(OUT)/test_wrench_gain
	$(OUT)/test_wrench_gain

clean:
	rm -rf $(OUT)

.PHONY: all test clean
