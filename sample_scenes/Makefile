# Batch pipeline over the sample scenes: scene -> slicemap -> pictures, one rule per step.
#
#   make -C sample_scenes -j4       every output below into $(BUILD) (default ../out/scenes)
#   make -C sample_scenes docs      the README pictures into $(DOCS) (`make docs` forces this)
#   make -C sample_scenes clean     remove $(BUILD)
#
# Each rule writes only its own targets, and slicemap writes every file through a temporary
# sibling with a unique name, renamed when complete: -j is safe, and an interrupted run leaves no
# half-written file that would look up to date. Outputs are byte-identical for the same inputs
# and options, so a second `make` does nothing (`make -q` exits 0). Every output also depends on
# the tool's sources ($(TOOL); empty it to ignore them).
#
#   scene ──voxelize──> NAME.surface.exr, NAME.solid.exr ──view──> NAME.MODE.view.png
#                                                        ──view --montage──> NAME.MODE.montage.png
#                                       NAME.solid.exr ──refract --slicemap──> NAME.refract.png
#   scene ──shadow --save-slicemap──> NAME.shadow.png + NAME.light.exr (+ .layerN.exr per opacity
#                                      class) ──shadow --slicemap──> NAME.shadow-side.png
#   scene ──cull --save-slicemap──> NAME.cull.png + NAME.cull.json + NAME.receivers.exr
#
# Options per scene: SHADOW_OPTS_NAME, SIDE_OPTS_NAME, CULL_OPTS_NAME, REFRACT_OPTS_NAME,
# VIEW_OPTS_NAME (for NAME.MODE.view.png: VIEW_OPTS_NAME.MODE).

SLICEMAP ?= ../.venv/bin/slicemap
BUILD ?= ../out/scenes
DOCS ?= ../docs
RESOLUTION ?= 128
TOOL ?= $(wildcard ../slicemap_cli/*.py ../slicemap_cli/*/*.py ../slicemap_cli/*/*/*.py ../slicemap_cli/*.glsl ../slicemap_cli/*/*.glsl ../slicemap_cli/*/*/*.glsl)

# numba caches its kernels with the venv, as the top-level Makefile does.
export NUMBA_CACHE_DIR ?= $(abspath ../.venv/numba-cache)

SCENE_EXTENSIONS = glb gltf obj ply

# What `make` builds: surface slicemaps of every scene, solids of the closed ones.
SURFACE = tree creature room
SOLID = creature
SHADOW = tree
CULL = room

OUTPUTS = \
	$(foreach n,$(SURFACE),$(BUILD)/$(n).surface.exr $(BUILD)/$(n).surface.view.png) \
	$(foreach n,$(SOLID),$(BUILD)/$(n).solid.exr $(BUILD)/$(n).solid.view.png \
		$(BUILD)/$(n).solid.montage.png $(BUILD)/$(n).refract.png) \
	$(foreach n,$(SHADOW),$(BUILD)/$(n).shadow.png $(BUILD)/$(n).light.exr $(BUILD)/$(n).shadow-side.png \
		$(BUILD)/$(n).light.view.png) \
	$(foreach n,$(CULL),$(BUILD)/$(n).cull.png $(BUILD)/$(n).cull.json $(BUILD)/$(n).receivers.exr \
		$(BUILD)/$(n).receivers.view.png)

SHADOW_OPTS_tree = --eye -4.5 4.2 6 --look-at -0.9 1.0 -0.6 --fov 45 --size 960 720
SIDE_OPTS_tree = --eye 7 2.5 -3 --look-at -0.5 1.2 -0.5 --fov 45 --size 960 720
CULL_OPTS_room = --receivers 'floor,wall_*' --casters 'table,lamp,chair,crate_*,balloon,satellite' \
	--eye 5.2 4.6 5.0 --look-at 0.4 0.5 -0.9 --fov 42
REFRACT_OPTS_creature = --size 960 720 --absorb 0.6 0.25 0.08
VIEW_OPTS_room.surface = --eye 5.2 4.6 5.0 --look-at 0.4 0.5 -0.9 --fov 42
VIEW_OPTS_room.receivers = $(VIEW_OPTS_room.surface)

.PHONY: all docs clean
.DELETE_ON_ERROR:

all: $(OUTPUTS)

$(BUILD) $(BUILD)/docs:
	mkdir -p $@

# Side files the scenes read.
$(addprefix $(BUILD)/creature.,surface.exr solid.exr refract.png): creature.mtl
$(addprefix $(BUILD)/room.,surface.exr cull.png cull.json receivers.exr): room.bin

# Rules that read the scene itself, one set per scene file extension.
define scene_rules
$(BUILD)/%.surface.exr: %.$(1) $(TOOL) | $(BUILD)
	$$(SLICEMAP) voxelize $$< --mode surface -r $(RESOLUTION) -o $$@

$(BUILD)/%.solid.exr: %.$(1) $(TOOL) | $(BUILD)
	$$(SLICEMAP) voxelize $$< --mode solid -r $(RESOLUTION) -o $$@

$(BUILD)/%.refract.png: %.$(1) $(BUILD)/%.solid.exr $(TOOL)
	$$(SLICEMAP) refract $$< --slicemap $(BUILD)/$$*.solid.exr -o $$@ $$(REFRACT_OPTS_$$*)

# One run makes the picture and the light's slicemaps (a multi-target pattern rule: one recipe
# for both targets).
$(BUILD)/%.shadow.png $(BUILD)/%.light.exr: %.$(1) $(TOOL) | $(BUILD)
	$$(SLICEMAP) shadow $$< --save-slicemap $(BUILD)/$$*.light.exr -o $(BUILD)/$$*.shadow.png $$(SHADOW_OPTS_$$*)

$(BUILD)/%.shadow-side.png: %.$(1) $(BUILD)/%.light.exr $(TOOL)
	$$(SLICEMAP) shadow $$< --slicemap $(BUILD)/$$*.light.exr -o $$@ $$(SIDE_OPTS_$$*)

$(BUILD)/%.cull.png $(BUILD)/%.cull.json $(BUILD)/%.receivers.exr: %.$(1) $(TOOL) | $(BUILD)
	$$(SLICEMAP) cull $$< $$(CULL_OPTS_$$*) --save-slicemap $(BUILD)/$$*.receivers.exr \
		--render $(BUILD)/$$*.cull.png --report $(BUILD)/$$*.cull.json
endef
$(foreach ext,$(SCENE_EXTENSIONS),$(eval $(call scene_rules,$(ext))))

# Pictures of any slicemap.
$(BUILD)/%.view.png: $(BUILD)/%.exr $(TOOL)
	$(SLICEMAP) view $< -o $@ $(VIEW_OPTS_$*)

$(BUILD)/%.montage.png: $(BUILD)/%.exr $(TOOL)
	$(SLICEMAP) view $< --montage -o $@

# -- the README pictures -------------------------------------------------------------------------

DOC_PICTURES = $(addprefix $(DOCS)/,shadow_tree.png refract_creature.png cull_room.png \
	view_creature.png view_montage.png scatter_creature.png)

docs: $(DOC_PICTURES)

$(DOCS)/shadow_tree.png: tree.glb $(TOOL)
	$(SLICEMAP) shadow tree.glb -o $@ --eye -4.5 4.2 6 --look-at -0.9 1.0 -0.6 --fov 45 --size 960 720

$(DOCS)/refract_creature.png: creature.obj creature.mtl $(TOOL)
	$(SLICEMAP) refract creature.obj -o $@ --size 960 720 -r 512 --absorb 0.6 0.25 0.08

# Jade: the object's two solid slicemaps at 256, a floor for its shadow, 4 samples per pixel.
$(DOCS)/scatter_creature.png: creature.obj creature.mtl $(TOOL)
	$(SLICEMAP) scatter creature.obj -o $@ --medium jade --size 960 720 --samples 4 --ambient 0.15 --intensity 4

$(DOCS)/cull_room.png: room.gltf room.bin $(TOOL)
	$(SLICEMAP) cull room.gltf --receivers 'floor,wall_*' \
		--casters 'table,lamp,chair,crate_*,balloon,satellite' \
		--eye 5.2 4.6 5.0 --look-at 0.4 0.5 -0.9 --fov 42 --render $@

# The view pictures come from their own slicemap, at a resolution where voxels show.
$(BUILD)/docs/creature.solid.exr: creature.obj creature.mtl $(TOOL) | $(BUILD)/docs
	$(SLICEMAP) voxelize creature.obj --mode solid -r 128 -o $@

# The camera of refract_creature.png (refract's default framing of the creature).
$(DOCS)/view_creature.png: $(BUILD)/docs/creature.solid.exr $(TOOL)
	$(SLICEMAP) view $< -o $@ --size 960 720 --eye 0.73 1.23 2.35 --look-at -0.09 0.53 0 --fov 35

$(DOCS)/view_montage.png: $(BUILD)/docs/creature.solid.exr $(TOOL)
	$(SLICEMAP) view $< --montage --slices 2..44:3 -o $@

clean:
	rm -rf $(BUILD)
