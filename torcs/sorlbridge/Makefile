# sorlbridge: TORCS robot module speaking the SCR protocol (docs/torcs-protocol.md).
# Usually built by scripts/install-torcs.sh, which passes TORCS_SRC (the extracted Debian source
# headers) and BUILD. Needs g++, libplib-dev, and the torcs package's libtgf/librobottools.
TORCS_SRC ?= $(error set TORCS_SRC to the extracted torcs source tree (the dir holding src/))
TORCS_LIB ?= /usr/lib/x86_64-linux-gnu/torcs/lib
TORCS_INCLUDE ?= $(BUILD)/include
BUILD ?= build

CXX ?= g++
CXXFLAGS ?= -O2 -g
CXXFLAGS += -std=c++17 -fPIC -Wall -Wextra -Wno-unused-parameter -fvisibility=hidden
CPPFLAGS += -I$(TORCS_SRC)/src/interfaces -I$(TORCS_SRC)/src/libs/tgf \
            -I$(TORCS_SRC)/src/libs/robottools -I$(TORCS_SRC)/src/linux -I$(TORCS_INCLUDE)
LDFLAGS += -shared -L$(TORCS_LIB) -Wl,-rpath,$(TORCS_LIB) -Wl,--no-undefined
LDLIBS += -lrobottools -ltgf -lm

SRCS := src/bridge.cpp src/protocol.cpp src/observation.cpp src/scr.cpp src/sensors.cpp \
        src/net.cpp src/gearbox.cpp
OBJS := $(SRCS:src/%.cpp=$(BUILD)/obj/%.o)

all: $(BUILD)/sorlbridge.so

# track.h includes <tmath/linalg_t.h>: tmath is src/libs/math.
$(TORCS_INCLUDE)/tmath:
	@mkdir -p $(TORCS_INCLUDE)
	ln -sfn $(abspath $(TORCS_SRC))/src/libs/math $@

$(BUILD)/obj/%.o: src/%.cpp $(wildcard src/*.h) | $(TORCS_INCLUDE)/tmath
	@mkdir -p $(dir $@)
	$(CXX) $(CPPFLAGS) $(CXXFLAGS) -c $< -o $@

$(BUILD)/sorlbridge.so: $(OBJS)
	$(CXX) $(CXXFLAGS) $(LDFLAGS) -o $@ $^ $(LDLIBS)

clean:
	rm -rf $(BUILD)/obj $(BUILD)/sorlbridge.so

.PHONY: all clean

# Parser fuzz test under ASan/UBSan (no TORCS needed).
fuzz: $(BUILD)/fuzz_scr
	$(BUILD)/fuzz_scr $(FUZZ_ITERS)

$(BUILD)/fuzz_scr: tools/fuzz_scr.cpp src/scr.cpp src/scr.h
	@mkdir -p $(BUILD)
	$(CXX) -std=c++17 -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all \
	    -o $@ tools/fuzz_scr.cpp src/scr.cpp

.PHONY: fuzz
