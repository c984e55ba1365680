# The C++ port of the thesis's detour rule: `make` builds build/libdetour_thesis_cpp.so,
# which `PLIANT_PLUGIN_DIR=examples/cpp/detour_thesis/build` lets pipeline.ron name as
# `plugin: "detour_thesis_cpp"`. Needs a C++17 compiler (g++ or clang++) and make.
CXX ?= c++
PLIANT_INCLUDE ?= ../../../core/sdk/include
CXXFLAGS ?= -O2
CXXFLAGS += -std=c++17 -fPIC -Wall -Wextra -Werror -fvisibility=hidden -I$(PLIANT_INCLUDE)
OUT ?= build

all: $(OUT)/libdetour_thesis_cpp.so

$(OUT)/libdetour_thesis_cpp.so: detour_thesis.cpp $(PLIANT_INCLUDE)/pliant.h $(PLIANT_INCLUDE)/pliant.hpp
	mkdir -p $(OUT)
	$(CXX) $(CXXFLAGS) -shared -o $@ detour_thesis.cpp

clean:
	rm -rf $(OUT)

.PHONY: all clean
