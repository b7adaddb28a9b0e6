# Real-photo worlds, front camera (KITTI layout): the orthophotos of ../shared/data/orthophotos
# ($PUREACL_ORTHOPHOTOS) as satellite map and ground texture, procedural occluders on top.
# pureacl sim --config sim_photo --out data/photo_front
# Gorinchem is held out entirely (test2 only). Credits and licences: docs/TRAINING.md "Real-photo worlds".
seed: 20
rig: front
size: null            # 320x96
splits:
  train_towns: 4
  test_towns: 1
  drives_per_town: 10
  test_drives_per_town: 6
  frames_per_drive: 50    # 4 places x 10 drives x 50 = 2000 training frames; Gorinchem 6 x 50 = 300 (test2)
  val_frames: 40
  same_area_frames: 40
satellite:
  misregistration_m: 0.5
  tile_size: 640          # 512 px at mercator_mpp(lat, 18, 2) is only 94.5 m at Gorinchem's 51.8 deg N (< 96.1 m)
drive:
  speed_min: 3.0
  speed_max: 9.0
  moving_cars: 6
  pedestrians: 12
write:
  masks: true
photo:
  # Paris, Manila and west Las Vegas are too small or have no road where the 96-m patch fits: not used
  places: [deeposlandia-inria-austin, fair-utilities-kampala-oam, apls-spacenet-vegas, weitsicht-vienna,
           deepforest-pdok-gorinchem]
  test_places: [deepforest-pdok-gorinchem]
