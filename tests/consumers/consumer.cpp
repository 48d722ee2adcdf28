// A user's program: renders a one-layer puppet at a pose through the umbrella header.
#include <lpuppet/lpuppet.hpp>

#include <iostream>

int main() {
  lpuppet::Puppet p;
  p.width = 40;
  p.height = 30;
  lpuppet::Layer l;
  l.name = "box";
  l.alpha = lpuppet::Mask(40, 30, 1, 0);
  l.texture = lpuppet::ImageF(40, 30, 3, 0.5f);
  for (int y = 10; y < 20; ++y)
    for (int x = 10; x < 30; ++x) l.alpha(x, y) = 255;
  l.handles = {lpuppet::Vec2d(15, 15)};
  p.layers.push_back(l);
  lpuppet::build_puppet(p);
  lpuppet::Pose pose = lpuppet::Pose::reference(p);
  pose.layers[0] << 0.2, 3, 1;
  const lpuppet::Rendering r = lpuppet::render(p, pose);
  int covered = 0;
  for (int v : r.layer.data) covered += v == 0;
  std::cout << "consumer: " << p.layers[0].mesh.face_count() << " faces, " << covered << " pixels covered\n";
  return covered > 150 && covered < 250 ? 0 : 1;
}
