// Plays a KITTI-layout sequence into `vopyd serve` the way a VO pipeline
// would: each frame of image_02 with its VO points (vo_mono) at a fixed
// rate, replies received between frames, latency and drops reported.
//
//   vo_player NAME SEQ_DIR [--fps F] [--repeat R] [--points vo_mono|vo_stereo] [--out DIR]
//
// SEQ_DIR is one sequence (e.g. examples/data/sample/seq_0000): image_02/data/*.png,
// VO_POINTS/<frame>.txt and calib_cam_to_cam.txt (K_02). --repeat plays it R
// times. --out writes the first OK map of each frame to DIR/<frame>.f32
// (height * width little-endian floats). The last line is the summary:
//   sent N answered A ok O rejected R dropped D latency_p50_ms X latency_max_ms Y
#define STB_IMAGE_IMPLEMENTATION
#define STBI_ONLY_PNG
#include <stb_image.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "vopyd_client.hpp"

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

struct Frame {
    std::string stem;
    int width = 0, height = 0;
    std::vector<uint8_t> rgb;
    std::vector<float> xyz;
};

// fx, fy, cx, cy of the left colour camera from a KITTI calib_cam_to_cam.txt.
std::array<float, 4> read_k02(const fs::path &path) {
    std::ifstream in(path);
    std::string line;
    while (std::getline(in, line)) {
        if (line.rfind("K_02:", 0) == 0) {
            std::istringstream s(line.substr(5));
            float k[9];
            for (float &v : k) s >> v;
            if (s) return {k[0], k[4], k[2], k[5]};
        }
    }
    throw std::runtime_error(path.string() + ": no K_02 line");
}

std::vector<float> read_points(const fs::path &path) {
    std::ifstream in(path);
    if (!in) throw std::runtime_error(path.string() + ": cannot open");
    std::vector<float> xyz;
    std::string line;
    while (std::getline(in, line)) {
        line = line.substr(0, line.find('#'));
        std::replace(line.begin(), line.end(), ',', ' ');
        std::istringstream s(line);
        float p[3];
        if (s >> p[0] >> p[1] >> p[2]) xyz.insert(xyz.end(), p, p + 3);
    }
    return xyz;
}

std::vector<Frame> load_sequence(const fs::path &dir, const std::string &points) {
    std::vector<fs::path> pngs;
    for (auto &e : fs::directory_iterator(dir / "image_02" / "data"))
        if (e.path().extension() == ".png") pngs.push_back(e.path());
    std::sort(pngs.begin(), pngs.end());
    std::vector<Frame> frames;
    for (auto &png : pngs) {
        Frame f;
        f.stem = png.stem().string();
        int channels = 0;
        unsigned char *rgb = stbi_load(png.c_str(), &f.width, &f.height, &channels, 3);
        if (!rgb) throw std::runtime_error(png.string() + ": " + stbi_failure_reason());
        f.rgb.assign(rgb, rgb + size_t(f.width) * f.height * 3);
        stbi_image_free(rgb);
        f.xyz = read_points(dir / points / (f.stem + ".txt"));
        frames.push_back(std::move(f));
    }
    if (frames.empty()) throw std::runtime_error((dir / "image_02/data").string() + ": no PNG frames");
    return frames;
}

struct InFlight {
    size_t frame;
    Clock::time_point sent;
};

}  // namespace

int main(int argc, char **argv) {
    if (argc < 3) {
        std::cerr << "usage: " << argv[0]
                  << " NAME SEQ_DIR [--fps F] [--repeat R] [--points vo_mono|vo_stereo] [--out DIR]\n";
        return 2;
    }
    std::string name = argv[1];
    fs::path dir = argv[2];
    double fps = 10;
    int repeat = 1;
    std::string points = "vo_mono";
    fs::path out;
    for (int i = 3; i + 1 < argc; i += 2) {
        std::string flag = argv[i];
        if (flag == "--fps") fps = std::stod(argv[i + 1]);
        else if (flag == "--repeat") repeat = std::stoi(argv[i + 1]);
        else if (flag == "--points") points = argv[i + 1];
        else if (flag == "--out") out = argv[i + 1];
        else {
            std::cerr << "unknown option " << flag << "\n";
            return 2;
        }
    }
    try {
        // Decoded up front, so that streaming measures the service, not PNG decoding.
        auto frames = load_sequence(dir, points);
        auto k = read_k02(dir / "calib_cam_to_cam.txt");
        if (!out.empty()) fs::create_directories(out);
        vopyd::Client client(name);

        std::map<uint64_t, InFlight> in_flight;
        std::vector<double> latencies_ms;
        std::vector<bool> written(frames.size(), false);
        size_t sent = 0, ok = 0, rejected = 0;
        auto handle = [&](vopyd::Depth depth) {
            auto it = in_flight.find(depth.header().seq);
            if (it == in_flight.end()) return;  // another client's reply
            double ms = std::chrono::duration<double, std::milli>(Clock::now() - it->second.sent).count();
            const Frame &f = frames[it->second.frame];
            if (depth.status() == VOPYD_STATUS_OK) {
                ok++;
                latencies_ms.push_back(ms);
                if (!out.empty() && !written[it->second.frame]) {
                    std::ofstream o(out / (f.stem + ".f32"), std::ios::binary);
                    o.write(reinterpret_cast<const char *>(depth.data()),
                            std::streamsize(depth.size() * sizeof(float)));
                    written[it->second.frame] = true;
                }
            } else {
                rejected++;
            }
            std::printf("frame %s seq %llu: %s, %.2f ms\n", f.stem.c_str(),
                        (unsigned long long)depth.header().seq, vopyd_status_name(depth.status()), ms);
            in_flight.erase(it);
        };

        auto period = std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(1.0 / fps));
        auto next = Clock::now();
        uint64_t last_seq = 0;
        for (int r = 0; r < repeat; r++) {
            for (size_t i = 0; i < frames.size(); i++) {
                // Take replies until the frame is due, as a VO loop would between camera frames.
                for (auto now = Clock::now(); now < next; now = Clock::now()) {
                    auto left = std::chrono::duration_cast<std::chrono::milliseconds>(next - now);
                    if (auto d = client.receive(left)) handle(std::move(*d));
                }
                next += period;
                const Frame &f = frames[i];
                vopyd_frame_layout layout{uint32_t(f.width), uint32_t(f.height), 0, VOPYD_PIXEL_RGB8,
                                          uint32_t(f.xyz.size() / 3)};
                auto frame = client.loan(layout);
                std::copy(f.rgb.begin(), f.rgb.end(), frame.image());
                frame.write_points(f.xyz.data(), f.xyz.size() / 3);
                vopyd_frame_info info{};
                info.fx = k[0];
                info.fy = k[1];
                info.cx = k[2];
                info.cy = k[3];
                info.points_frame = VOPYD_POINTS_CAMERA;
                in_flight[frame.seq()] = {i, Clock::now()};
                last_seq = client.send(std::move(frame), info);
                sent++;
            }
        }
        // The server always answers the newest frame, and replies arrive in
        // order: once the last one is in, whatever is still missing was dropped.
        while (in_flight.count(last_seq)) {
            auto d = client.receive(std::chrono::seconds(60));
            if (!d) break;
            handle(std::move(*d));
        }
        while (auto d = client.receive(std::chrono::milliseconds(0))) handle(std::move(*d));

        std::sort(latencies_ms.begin(), latencies_ms.end());
        double p50 = latencies_ms.empty() ? 0 : latencies_ms[latencies_ms.size() / 2];
        double max = latencies_ms.empty() ? 0 : latencies_ms.back();
        size_t answered = ok + rejected;
        std::printf("sent %zu answered %zu ok %zu rejected %zu dropped %zu latency_p50_ms %.2f latency_max_ms %.2f\n",
                    sent, answered, ok, rejected, sent - answered, p50, max);
        return ok > 0 ? 0 : 1;
    } catch (const std::exception &e) {
        std::cerr << "vo_player: " << e.what() << "\n";
        return 1;
    }
}
