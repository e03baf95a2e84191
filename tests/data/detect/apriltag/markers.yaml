# the Duckietown photos: tag36h11, tag_size 0.065 m (test_info.yaml)
dictionary: tag36h11
size_m: 0.065
on_ground: false
