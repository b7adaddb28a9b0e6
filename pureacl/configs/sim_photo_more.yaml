# Real-photo worlds with more places (front camera, KITTI layout): the five places of sim_photo plus
# Paris and west Las Vegas, whose streets do not fit the 96-m patch, and random untraced drive lines
# over any valid ground on every training place (photo.virtual_roads; docs/TRAINING.md "Round 12").
# Manila is left out: its scene's licence is unchecked (OAM-TCD holds CC BY-NC scenes too).
# Gorinchem is held out entirely (test2 only, traced lane only). Credits: docs/TRAINING.md "Real-photo worlds".
# pureacl sim --config sim_photo_more --out data/photo_more
seed: 22
rig: front
size: null            # 320x96
splits:
  train_towns: 6
  test_towns: 1
  drives_per_town: 10
  test_drives_per_town: 6
  frames_per_drive: 50    # 6 places x 10 drives x 50 = 3000 training frames
  val_frames: 40
  same_area_frames: 40
satellite:
  misregistration_m: 0.5
  tile_size: 640
drive:
  speed_min: 3.0
  speed_max: 9.0
  moving_cars: 6
  pedestrians: 12
write:
  masks: true
photo:
  places: [deeposlandia-inria-austin, fair-utilities-kampala-oam, apls-spacenet-vegas, weitsicht-vienna,
           apls-spacenet-paris, ramp-code-spacenet-vegas,
           deepforest-pdok-gorinchem]
  test_places: [deepforest-pdok-gorinchem]
  virtual_roads: 6
