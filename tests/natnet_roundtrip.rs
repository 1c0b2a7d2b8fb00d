//! emit → parse round trips with proptest-generated Reprs, for each bitstream version 2.5, 2.6,
//! 2.7, 2.9, 2.10, 3.0, 3.1, 4.0, 4.1, 4.2 and 4.3. Generated values are consistent with their
//! version (fields a version lacks are `None`/empty), which is what `parse` always produces.

use facebridge::wire::natnet::*;
use proptest::collection::vec;
use proptest::option;
use proptest::prelude::*;

fn coord() -> impl Strategy<Value = f32> {
    -100.0f32..100.0
}
fn vec3() -> impl Strategy<Value = Vec3> {
    [coord(), coord(), coord()]
}
fn quat() -> impl Strategy<Value = Quat> {
    [coord(), coord(), coord(), coord()]
}
fn name() -> impl Strategy<Value = Name> {
    vec(1u8..=255, 0..10).prop_map(Name)
}
fn when<T: std::fmt::Debug + Clone + 'static>(
    present: bool,
    s: impl Strategy<Value = T> + 'static,
) -> BoxedStrategy<Option<T>> {
    if present {
        s.prop_map(Some).boxed()
    } else {
        Just(None).boxed()
    }
}
fn items<T: std::fmt::Debug + Clone + 'static>(
    present: bool,
    s: impl Strategy<Value = T> + 'static,
    max: usize,
) -> BoxedStrategy<Vec<T>> {
    if present {
        vec(s, 0..max).boxed()
    } else {
        Just(Vec::new()).boxed()
    }
}

fn rigid_body(v: Version) -> impl Strategy<Value = RigidBody> {
    let marker = (vec3(), any::<i32>(), coord()).prop_map(|(position, id, size)| RigidBodyMarker {
        position,
        id,
        size,
    });
    (
        any::<i32>(),
        vec3(),
        quat(),
        items(v.has_rb_marker_block(), marker, 3),
        coord(),
        when(v.has_rb_params(), any::<u16>()),
    )
        .prop_map(
            |(id, position, orientation, markers, mean_error, params)| RigidBody {
                id,
                position,
                orientation,
                markers,
                mean_error,
                params,
            },
        )
}

fn bundle() -> impl Strategy<Value = AnalogBundle> {
    (any::<i32>(), vec(vec(coord(), 0..4), 0..3))
        .prop_map(|(id, channels)| AnalogBundle { id, channels })
}

fn asset() -> impl Strategy<Value = Asset> {
    let rb = (any::<i32>(), vec3(), quat(), coord(), any::<u16>()).prop_map(
        |(id, position, orientation, mean_error, params)| AssetRigidBody {
            id,
            position,
            orientation,
            mean_error,
            params,
        },
    );
    let m = (any::<i32>(), vec3(), coord(), any::<u16>(), coord()).prop_map(
        |(id, position, size, params, residual)| AssetMarker {
            id,
            position,
            size,
            params,
            residual,
        },
    );
    (any::<i32>(), vec(rb, 0..3), vec(m, 0..3)).prop_map(|(id, rigid_bodies, markers)| Asset {
        id,
        rigid_bodies,
        markers,
    })
}

fn labeled(v: Version) -> impl Strategy<Value = LabeledMarker> {
    (
        any::<u32>(),
        vec3(),
        coord(),
        when(v.has_marker_params(), any::<u16>()),
        when(v.has_residual(), coord()),
    )
        .prop_map(|(id, position, size, params, residual)| LabeledMarker {
            id,
            position,
            size,
            params,
            residual,
        })
}

fn suffix(v: Version) -> impl Strategy<Value = FrameSuffix> {
    let timestamp: BoxedStrategy<Option<f64>> = match v.timestamp_size() {
        0 => Just(None).boxed(),
        4 => (0.0f32..1e5).prop_map(|t| Some(f64::from(t))).boxed(),
        _ => (0.0f64..1e7).prop_map(Some).boxed(),
    };
    let ticks = v.has_tick_timestamps();
    let precise = v.has_precision_timestamp();
    (
        when(v.has_latency(), coord()),
        any::<(u32, u32)>(),
        timestamp,
        (
            when(ticks, any::<u64>()),
            when(ticks, any::<u64>()),
            when(ticks, any::<u64>()),
        ),
        (when(precise, any::<u32>()), when(precise, any::<u32>())),
        when(v.has_frame_params(), any::<u16>()),
    )
        .prop_map(
            |(latency, (timecode, timecode_subframe), timestamp, (a, b, c), (ps, pf), params)| {
                FrameSuffix {
                    latency,
                    timecode,
                    timecode_subframe,
                    timestamp,
                    camera_mid_exposure: a,
                    camera_data_received: b,
                    transmit: c,
                    precision_timestamp_secs: ps,
                    precision_timestamp_frac: pf,
                    params,
                }
            },
        )
}

fn frame(v: Version) -> impl Strategy<Value = FrameRepr> {
    let marker_set =
        (name(), vec(vec3(), 0..4)).prop_map(|(name, markers)| MarkerSet { name, markers });
    let skeleton =
        (any::<i32>(), vec(rigid_body(v), 0..3)).prop_map(|(id, bones)| Skeleton { id, bones });
    (
        any::<i32>(),
        vec(marker_set, 0..3),
        vec(vec3(), 0..4),
        vec(rigid_body(v), 0..3),
        vec(skeleton, 0..2),
        items(v.has_assets(), asset(), 2),
        vec(labeled(v), 0..4),
        items(v.has_force_plates(), bundle(), 2),
        items(v.has_devices(), bundle(), 2),
        suffix(v),
    )
        .prop_map(
            move |(
                frame_number,
                marker_sets,
                legacy_markers,
                rigid_bodies,
                skeletons,
                assets,
                labeled_markers,
                force_plates,
                devices,
                suffix,
            )| {
                FrameRepr {
                    version: v,
                    frame_number,
                    marker_sets,
                    legacy_markers,
                    rigid_bodies,
                    skeletons,
                    assets,
                    labeled_markers,
                    force_plates,
                    devices,
                    suffix,
                }
            },
        )
}

fn rb_desc(v: Version) -> impl Strategy<Value = RigidBodyDesc> {
    let with_names = v.has_description_marker_names();
    let marker = (vec3(), any::<i32>(), when(with_names, name())).prop_map(
        |(position, required_label, name)| RigidBodyDescMarker {
            position,
            required_label,
            name,
        },
    );
    (
        name(),
        any::<i32>(),
        any::<i32>(),
        vec3(),
        when(v.has_rotation_offset(), quat()),
        items(v.has_description_markers(), marker, 3),
    )
        .prop_map(
            |(name, id, parent_id, offset, rotation_offset, markers)| RigidBodyDesc {
                name,
                id,
                parent_id,
                offset,
                rotation_offset,
                markers,
            },
        )
}

fn description(v: Version) -> BoxedStrategy<Description> {
    let marker_set = (name(), vec(name(), 0..4)).prop_map(|(name, marker_names)| {
        Description::MarkerSet(MarkerSetDesc { name, marker_names })
    });
    let skeleton = (name(), any::<i32>(), vec(rb_desc(v), 0..3))
        .prop_map(|(name, id, bones)| Description::Skeleton(SkeletonDesc { name, id, bones }));
    let camera = (name(), vec3(), quat()).prop_map(|(name, position, orientation)| {
        Description::Camera(CameraDesc {
            name,
            position,
            orientation,
        })
    });
    let mut choices: Vec<BoxedStrategy<Description>> = vec![
        marker_set.boxed(),
        rb_desc(v).prop_map(Description::RigidBody).boxed(),
        skeleton.boxed(),
        camera.boxed(),
    ];
    if v.has_analog_descriptions() {
        let plate = (
            (any::<i32>(), name(), coord(), coord(), vec3()),
            (
                vec(coord(), 144),
                vec(coord(), 12),
                any::<i32>(),
                any::<i32>(),
                vec(name(), 0..3),
            ),
        )
            .prop_map(
                |(
                    (id, serial, width, length, origin),
                    (cal_matrix, corners, plate_type, channel_data_type, channel_names),
                )| {
                    Description::ForcePlate(ForcePlateDesc {
                        id,
                        serial,
                        width,
                        length,
                        origin,
                        cal_matrix,
                        corners,
                        plate_type,
                        channel_data_type,
                        channel_names,
                    })
                },
            );
        let device = (
            any::<i32>(),
            name(),
            name(),
            any::<i32>(),
            any::<i32>(),
            vec(name(), 0..3),
        )
            .prop_map(
                |(id, name, serial, device_type, channel_data_type, channel_names)| {
                    Description::Device(DeviceDesc {
                        id,
                        name,
                        serial,
                        device_type,
                        channel_data_type,
                        channel_names,
                    })
                },
            );
        choices.push(plate.boxed());
        choices.push(device.boxed());
    }
    if v.has_assets() {
        let marker = (name(), any::<i32>(), vec3(), coord(), any::<u16>()).prop_map(
            |(name, id, position, size, params)| AssetMarkerDesc {
                name,
                id,
                position,
                size,
                params,
            },
        );
        let asset = (
            name(),
            any::<i32>(),
            any::<i32>(),
            vec(rb_desc(v), 0..2),
            vec(marker, 0..3),
        )
            .prop_map(|(name, asset_type, asset_id, rigid_bodies, markers)| {
                Description::Asset(AssetDesc {
                    name,
                    asset_type,
                    asset_id,
                    rigid_bodies,
                    markers,
                })
            });
        choices.push(asset.boxed());
        // 4.1+ descriptions carry their size, so unknown types survive as raw bodies.
        let unparsed = (7i32..1000, vec(any::<u8>(), 0..12))
            .prop_map(|(kind, body)| Description::Unparsed { kind, body });
        choices.push(unparsed.boxed());
    }
    proptest::strategy::Union::new(choices).boxed()
}

fn modeldef(v: Version) -> impl Strategy<Value = ModelDefRepr> {
    vec(description(v), 0..5).prop_map(move |descriptions| ModelDefRepr {
        version: v,
        descriptions,
    })
}

fn check_frame(repr: &FrameRepr) -> Result<(), TestCaseError> {
    let len = repr.buffer_len();
    let mut buf = vec![0u8; len];
    prop_assert_eq!(repr.emit(&mut buf).expect("emits"), len);
    let view = FrameOfData::parse(&buf, repr.version).expect("parses back");
    prop_assert_eq!(view.frame_number(), repr.frame_number);
    prop_assert_eq!(view.labeled_markers().len(), repr.labeled_markers.len());
    prop_assert_eq!(&view.to_repr(), repr);
    // Too small a buffer is an error, never a panic or a partial write reported as success.
    let short = repr.emit(&mut buf[..len - 1]);
    prop_assert!(
        matches!(short, Err(Error::BufferTooSmall { .. })),
        "{:?}",
        short
    );
    if repr.version.has_section_sizes() {
        // 4.1+: an unwanted section is skipped by its byte count and the rest still decodes.
        let lean =
            FrameOfData::parse_with(&buf, repr.version, Sections::LABELED_MARKERS).expect("parses");
        prop_assert_eq!(
            lean.section(Section::RigidBodies).state,
            SectionState::Skipped
        );
        prop_assert_eq!(lean.rigid_bodies().count(), 0);
        prop_assert_eq!(
            lean.labeled_markers().collect::<Vec<_>>(),
            repr.labeled_markers.clone()
        );
    }
    Ok(())
}

fn check_modeldef(repr: &ModelDefRepr) -> Result<(), TestCaseError> {
    let len = repr.buffer_len();
    let mut buf = vec![0u8; len];
    prop_assert_eq!(repr.emit(&mut buf).expect("emits"), len);
    let back = ModelDefRepr::parse(&buf, repr.version).expect("parses back");
    prop_assert_eq!(&back, repr);
    Ok(())
}

macro_rules! per_version {
    ($($test:ident: ($major:literal, $minor:literal)),* $(,)?) => {$(
        mod $test {
            use super::*;
            const V: Version = Version::new($major, $minor);
            proptest! {
                #![proptest_config(ProptestConfig { cases: 48, failure_persistence: None, ..ProptestConfig::default() })]
                #[test]
                fn frame_round_trip(repr in frame(V)) {
                    check_frame(&repr)?;
                }
                #[test]
                fn modeldef_round_trip(repr in modeldef(V)) {
                    check_modeldef(&repr)?;
                }
            }
        }
    )*};
}

per_version! {
    v2_5: (2, 5), v2_6: (2, 6), v2_7: (2, 7), v2_9: (2, 9), v2_10: (2, 10), v3_0: (3, 0), v3_1: (3, 1),
    v4_0: (4, 0), v4_1: (4, 1), v4_2: (4, 2), v4_3: (4, 3),
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, failure_persistence: None, ..ProptestConfig::default() })]
    #[test]
    fn server_info_round_trip(name in vec(1u8..=255, 0..255), app in any::<[u8; 4]>(), nn in any::<[u8; 4]>(),
                              ext in option::of((any::<u64>(), any::<u16>(), any::<bool>(), any::<[u8; 4]>()))) {
        let info = ServerInfo {
            sender: Sender { name: Name(name), app_version: app, natnet_version: nn },
            ext: ext.map(|(f, p, m, g)| ServerExt { high_res_clock_frequency: f, data_port: p, is_multicast: m, multicast_group: g }),
        };
        let mut buf = vec![0u8; info.buffer_len()];
        info.emit(&mut buf).expect("emits");
        prop_assert_eq!(ServerInfo::parse(&buf).expect("parses"), info);
    }

    #[test]
    fn command_messages_round_trip(text in vec(1u8..=255, 0..40), stamp in any::<u64>(), ticks in any::<u64>(), value in any::<[u8; 4]>()) {
        let msgs = [
            Message::Request(Request { command: Name(text.clone()) }),
            Message::Response(Response::Value(ResponseValue(value))),
            Message::MessageString(MessageString { text: Name(text.clone()) }),
            Message::EchoRequest(EchoRequest { client_timestamp: stamp }),
            Message::EchoResponse(EchoResponse { client_timestamp: stamp, server_ticks: ticks }),
            Message::Connect(Connect::v4(None, true)),
            Message::Discovery(Connect::natnetlib([3, 0, 0, 0])),
            Message::KeepAlive,
            Message::Disconnect,
            Message::RequestModelDef,
            Message::RequestFrameOfData,
            Message::DisconnectByTimeout,
        ];
        for m in msgs {
            let mut buf = vec![0u8; m.buffer_len()];
            prop_assert_eq!(m.emit(&mut buf).expect("emits"), buf.len());
            prop_assert_eq!(Message::parse(&buf, Version::new(3, 0)).expect("parses"), m);
        }
        // A text response of any length except 4 round-trips as text.
        if text.len() != 3 {
            let m = Message::Response(Response::Text(Name(text)));
            let mut buf = vec![0u8; m.buffer_len()];
            m.emit(&mut buf).expect("emits");
            prop_assert_eq!(Message::parse(&buf, Version::new(3, 0)).expect("parses"), m);
        }
    }
}
